"""A deployment file checked whole before anything starts: the tables every process
reads (``runtime.config``: ``[bus]``, ``[emulator]``, ``[controller]``, ``[timing]``,
``[signals]``) and the supervisor's (``[supervisor]``, ``[supervisor.opcua]``,
``[supervisor.interlocks]``, ...), in lockstep runs too (the file is the
deployment's, whichever processes a run starts): every mistake, one line each, in
one :class:`runtime.config.ConfigError` (the CLI prints them and exits 2)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from emulator.rigfile import RigFileError, load_rig
from runtime.config import Config, ConfigError, load_config
from runtime.output import read_toml


def load_run_config(path: str | Path | None, overrides: Mapping[str, Any] | None = None
                    ) -> Config:
    """:func:`runtime.config.load_config` of ``path`` plus the checks of its
    ``[supervisor]`` tables; all the mistakes at once."""
    errs: list[str] = []
    cfg: Config | None = None
    try:
        cfg = load_config(path, overrides)
    except ConfigError as exc:
        errs += str(exc).splitlines()
    if path is not None:
        try:
            doc = read_toml(path, "config file", ConfigError)
        except ConfigError:  # said above already (not found, not TOML)
            doc = None
        if doc is not None and "supervisor" in doc:
            # imported here: the supervisor's config loads asyncua (~0.9 s of start-up),
            # which a file without a [supervisor] table never needs
            from supervisor.process.config import check_tables

            errs += [f"{path}: {e}" for e in check_tables(doc, Path(path).resolve().parent)]
    if cfg is not None and cfg.emulator.rig:
        try:
            load_rig(cfg.emulator.rig)
        except RigFileError as exc:
            errs += str(exc).splitlines()
    if errs or cfg is None:
        raise ConfigError("\n".join(errs))
    return cfg
