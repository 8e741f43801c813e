"""The run's own deployment file: the whole :class:`Config` (and the other processes'
tables) written as TOML into the output folder.

`twinrig experiment --supervisor` and `twinrig faults` start every process
with ``--config <out>/run.toml``: one file says everything the processes
ran with (so a run can be repeated from its folder), and it carries the
tables the command line cannot (``[supervisor]``, ``[faults]``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from runtime.config import Config, SignalMap, load_config


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML: {v!r}")


def dumps(doc: Mapping[str, Any]) -> str:
    """TOML for nested dicts of scalars, lists of scalars and lists of tables."""
    lines: list[str] = []

    def table(prefix: str, t: Mapping[str, Any]) -> None:
        subs = []
        for k, v in t.items():
            tables = isinstance(v, (list, tuple)) and v and all(isinstance(x, Mapping) for x in v)
            if isinstance(v, Mapping) or tables:
                subs.append((k, v))
            elif v is not None:
                lines.append(f"{k} = {_scalar(v)}")
        for k, v in subs:
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, Mapping):
                lines.append(f"\n[{name}]")
                table(name, v)
            else:
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table(name, item)

    table("", doc)
    return "\n".join(lines).lstrip("\n") + "\n"


def config_tables(cfg: Config) -> dict[str, dict[str, Any]]:
    """The config's tables (every field, so nothing depends on defaults elsewhere)."""
    out: dict[str, dict[str, Any]] = {}
    for f in dataclasses.fields(cfg):
        if f.name == "source":
            continue
        section = getattr(cfg, f.name)
        if isinstance(section, SignalMap):  # roles with their own scaling, the extras
            out[f.name] = section.as_table()
            continue
        if f.name == "fmu":  # the FMU plant's variable map is the table [plant.fmu]
            out["plant"] = {"fmu": dict(section.items())}
            continue
        out[f.name] = {g.name: _plain(getattr(section, g.name))
                       for g in dataclasses.fields(section)}
    return out


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):  # a nested table
        return {g.name: _plain(getattr(v, g.name)) for g in dataclasses.fields(v)}
    return list(v) if isinstance(v, tuple) else v


def foreign_tables(cfg: Config) -> dict[str, Any]:
    """The tables of the user's file other processes read (e.g. ``[supervisor]``)."""
    if cfg.source == "defaults":
        return {}
    try:
        with Path(cfg.source).open("rb") as fh:
            raw = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    return {k: v for k, v in raw.items() if k in ("supervisor",) and isinstance(v, dict)}


def write_run_config(cfg: Config, path: Path, extra: Mapping[str, Mapping[str, Any]]) -> Config:
    """Write ``cfg`` + the user's foreign tables + ``extra`` (merged per table) to
    ``path``; returns the config loaded back from it (its ``source`` is ``path``)."""
    doc: dict[str, Any] = config_tables(cfg)
    for name, t in foreign_tables(cfg).items():
        doc[name] = dict(t)
    for name, t in extra.items():
        doc[name] = {**doc.get(name, {}), **t}
    path.write_text(dumps(doc))
    return load_config(path)
