"""`twinrig fit` end to end: read the recording, fit each axis it maps, write the files."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from emulator.params import RigParams
from runtime.config import Config
from runtime.output import prepare_dir
from twinrig.twin.fit import AxisFit, FitSettings, Progress, fit_axis
from twinrig.twin.recording import Recording, RecordingError, read_recording
from twinrig.twin.report import write_all


@dataclass
class FitRun:
    recording: Recording
    fits: dict[int, AxisFit]
    params: RigParams
    paths: dict[str, Path]


def fit_recording(path: str | Path, cfg: Config, out: str | Path,
                  prior: RigParams | None = None, settings: FitSettings | None = None,
                  axes: Sequence[int] = (1, 2), progress: Progress | None = None) -> FitRun:
    rec = read_recording(path, cfg)
    todo = [a for a in axes if a in rec.axes]
    if not todo:
        raise RecordingError(f"{rec.source}: axis {' / '.join(map(str, axes))} not in the "
                             f"recording (it maps axis {' / '.join(map(str, rec.axes))})")
    prior = prior or RigParams()
    params = prior
    fits: dict[int, AxisFit] = {}
    for axis in todo:
        moved = rec.axes[axis].pos_m
        span = float(abs(max(moved[moved == moved]) - min(moved[moved == moved])))
        if span < 0.002:
            raise RecordingError(f"{rec.source}: axis {axis} moved {span * 1e3:.2f} mm in the "
                                 f"whole recording: nothing to fit (did its valve get commands "
                                 f"beyond the dead-zone?)")
        f = fit_axis(rec.axes[axis], axis, rec.tick_s, prior, settings, progress)
        fits[axis] = f
        params = params.with_axis(axis, f.params)
        if progress is not None:
            progress(f"[fit] axis {axis}: position fit {f.fit_percent:.2f} %, held out "
                     f"{f.held_out_percent:.2f} %, {len(f.identifiable())} of "
                     f"{len(f.results)} parameters identifiable ({f.seconds:.1f} s)")
    folder = prepare_dir(Path(out))
    paths = write_all(folder, rec, fits, params)
    return FitRun(rec, fits, params, paths)
