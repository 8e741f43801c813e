"""Writing run results: traces (CSV, SI units), metrics.json, and the output folder."""

from __future__ import annotations

import csv
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def prepare_dir(path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {str(out)!r}: {exc.strerror}") from exc
    if not os.access(out, os.W_OK):
        raise UserError(f"output folder {str(out)!r} is not writable")
    return out


class UserError(Exception):
    """A mistake of the user (bad argument, bad config, unwritable folder): one line, exit 2."""


def read_toml(path: str | os.PathLike[str], what: str,
              error: type[UserError] = UserError) -> dict[str, Any]:
    """A TOML file as a dict; a missing, unreadable or invalid file raises ``error``
    with one line naming it (``what``: e.g. "config file", "scenario file")."""
    src = str(path)
    try:
        with Path(path).open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{what} {src!r} not found") from None
    except OSError as exc:
        raise error(f"cannot read {what} {src!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{src}: not valid TOML: {exc}") from None


def write_csv(path: Path, columns: Mapping[str, Sequence[float] | np.ndarray]) -> Path:
    names = list(columns)
    data = [np.asarray(columns[n], dtype=float) for n in names]
    n = len(data[0]) if data else 0
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow([_fmt(col[i]) for col in data])
    return path


def _fmt(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


def read_csv(path: Path, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """A CSV of floats (empty = NaN) as columns; ``columns``: only those (in the
    file's order), the others are not converted. ``ValueError`` if one is missing."""
    with path.open(newline="") as fh:
        r = csv.reader(fh)
        names = next(r)
        if columns is None:
            rows = [[float(x) if x else math.nan for x in row] for row in r]
        else:
            missing = [c for c in columns if c not in names]
            if missing:
                raise ValueError(f"{path}: no column {missing[0]!r}")
            keep = [i for i, n in enumerate(names) if n in columns]
            names = [names[i] for i in keep]
            rows = [[float(row[i]) if row[i] else math.nan for i in keep] for row in r]
    arr = np.asarray(rows, dtype=float).reshape(-1, len(names))
    return {n: arr[:, i] for i, n in enumerate(names)}


def write_json(path: Path, obj: Any) -> Path:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")
    tmp.replace(path)  # atomic: a reader never sees half a file
    return path


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
