"""Recordings for `twinrig fit`: written from an emulated rig, read through the signal map.

Reading (:func:`read_recording`): a BLF or candump log (python-can's
``LogReader``), or a run folder holding one, decoded with the config's DBC
and ``[signals]`` (the roles ``command_axN``, ``position_axN`` and, where
mapped, ``p1_axN`` / ``p2_axN``; units to SI as the controller converts them).
The samples are put on a grid of the position messages' period (the median
spacing of their timestamps): a sample lands on the nearest grid point, a grid
point without one is a gap (no residual there). The command of grid interval
j is the newest command sent before its middle, held (as a DAC holds its last
code) through gaps in the commands.

Writing (:func:`record_emulated`): the excitation against the emulated rig in
one process, lockstep, through the real bus sides (the controller's
``ControllerIO`` encodes the commands through the signal map, the emulator's
bus side answers with the rig's sample messages), every frame written to the
log with the virtual time as its timestamp: the same frames a recording of
the rig over the bus holds.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np

from bus.codec import Codec
from bus.messages import DacCommand, Tick
from controller.process.bus_side import ControllerIO
from emulator.params import RigParams
from emulator.process.bus_side import TwinrigSide, VendorSide
from emulator.process.core import EmulatorCore
from emulator.station import Station, StationParams
from runtime.config import Config, apply_overrides, vendor_dbc
from runtime.output import UserError
from runtime.signalplan import resolve
from twinrig.twin.excitation import Excitation, ExcitationSpec

RECORDING_SUFFIXES = (".blf", ".log", ".asc")
MIN_SAMPLES = 200  # 1 s at 5 ms: less determines nothing


class RecordingError(UserError):
    """A recording `twinrig fit` cannot use (one line)."""


@dataclass(frozen=True)
class AxisRecord:
    """One axis on the grid: ``volts[j]`` held over interval j, ``pos_m[j]`` (NaN: a gap)
    measured at its start; pressures NaN where not recorded."""

    volts: np.ndarray
    pos_m: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray

    @property
    def has_pressures(self) -> bool:
        return bool(np.isfinite(self.p1_pa).any() and np.isfinite(self.p2_pa).any())


@dataclass(frozen=True)
class Recording:
    source: str
    period_s: float
    axes: dict[int, AxisRecord]
    frames: int
    gaps: int

    @property
    def n(self) -> int:
        return len(next(iter(self.axes.values())).pos_m)


def find_log(path: Path) -> Path:
    """``path`` itself, or the one recording in a run folder."""
    if path.is_dir():
        logs = sorted(p for p in path.iterdir() if p.suffix.lower() in RECORDING_SUFFIXES)
        if not logs:
            raise RecordingError(f"{path}: no recording (.blf, .log, .asc) in this folder")
        if len(logs) > 1:
            raise RecordingError(f"{path}: several recordings in this folder "
                                 f"({', '.join(p.name for p in logs)}): name one")
        return logs[0]
    if not path.exists():
        raise RecordingError(f"recording {str(path)!r} not found")
    if path.suffix.lower() not in RECORDING_SUFFIXES:
        raise RecordingError(f"recording {str(path)!r}: must be .blf, .log (candump) or .asc")
    return path


def read_recording(path: str | Path, cfg: Config) -> Recording:
    """The recording at ``path`` on its period grid (see the module docstring)."""
    log = find_log(Path(path))
    codec = Codec(cfg.bus.dbc, check_crc=cfg.bus.crc_check)
    sm = cfg.signals
    errors: list[str] = []
    plan = resolve(sm, codec, errors, cfg.source)
    if errors:
        raise RecordingError(errors[0])
    roles: dict[int, list[tuple[str, str]]] = {}  # frame id -> (role, signal)
    for axis in (1, 2):
        for role in (f"command_ax{axis}", f"position_ax{axis}", f"p1_ax{axis}", f"p2_ax{axis}"):
            split = sm.split(role)
            if split is not None:
                roles.setdefault(codec.frame_id(split[0]), []).append((role, split[1]))
    series: dict[str, list[tuple[float, float]]] = {}
    frames = 0
    try:
        with can.LogReader(str(log)) as reader:
            for msg in reader:
                frames += 1
                wanted = roles.get(msg.arbitration_id)
                if wanted is None or msg.is_extended_id or msg.is_error_frame:
                    continue
                d = codec.try_decode(msg)
                if d is None:
                    continue
                for role, sig in wanted:
                    value = float(d.values[sig])
                    lin = plan.scalings.get(role)
                    if lin is not None:
                        value = value * lin.factor + lin.offset
                    series.setdefault(role, []).append((float(msg.timestamp), value))
    except (OSError, ValueError, EOFError) as exc:
        raise RecordingError(f"{log}: cannot read the recording: {exc}") from None
    missing = [r for a in (1, 2) for r in (f"command_ax{a}", f"position_ax{a}")
               if r not in series]
    present = [a for a in (1, 2) if f"command_ax{a}" in series and f"position_ax{a}" in series]
    if not present:
        raise RecordingError(
            f"{log}: no frame maps to {' / '.join(missing)} through the config's [signals] "
            f"(DBC {Path(cfg.bus.dbc).name}); is this the rig's recording and its config?")
    ref = np.array([t for t, _ in series[f"position_ax{present[0]}"]])
    if len(ref) < MIN_SAMPLES:
        raise RecordingError(f"{log}: {len(ref)} position samples: too short to fit (at "
                             f"least {MIN_SAMPLES})")
    steps = np.diff(ref)
    steps = steps[steps > 0]
    if len(steps) == 0:
        raise RecordingError(f"{log}: the position frames carry no time stamps")
    period = float(np.median(steps))
    period_ms = round(period * 1e3)
    if period_ms < 1 or abs(period - period_ms * 1e-3) > 0.2e-3:
        raise RecordingError(f"{log}: the position samples come every {period * 1e3:.2f} ms: "
                             f"the plant is simulated in whole milliseconds")
    period = period_ms * 1e-3
    t0 = float(ref[0])
    n = round((float(ref[-1]) - t0) / period) + 1
    axes: dict[int, AxisRecord] = {}
    gaps = 0
    for axis in present:
        pos = _on_grid(series[f"position_ax{axis}"], t0, period, n)
        gaps += int(np.isnan(pos).sum())
        p1 = _on_grid(series.get(f"p1_ax{axis}", []), t0, period, n)
        p2 = _on_grid(series.get(f"p2_ax{axis}", []), t0, period, n)
        volts = _held(series[f"command_ax{axis}"], t0, period, n)
        axes[axis] = AxisRecord(volts, pos, p1, p2)
    return Recording(str(log), period, axes, frames, gaps)


def _on_grid(samples: Sequence[tuple[float, float]], t0: float, period: float,
             n: int) -> np.ndarray:
    out = np.full(n, np.nan)
    if not samples:
        return out
    arr = np.asarray(samples)
    j = np.rint((arr[:, 0] - t0) / period).astype(int)
    ok = (j >= 0) & (j < n)
    out[j[ok]] = arr[ok, 1]
    return out


def _held(samples: Sequence[tuple[float, float]], t0: float, period: float,
          n: int) -> np.ndarray:
    arr = np.asarray(samples)
    mids = t0 + (np.arange(n) + 0.5) * period
    idx = np.searchsorted(arr[:, 0], mids, side="right") - 1
    return np.where(idx >= 0, arr[np.clip(idx, 0, None), 1], 0.0)


# --------------------------------------------------------------------------- writing


def record_emulated(
    cfg: Config,
    path: str | Path,
    rig: RigParams | None = None,
    spec: ExcitationSpec | None = None,
    seed: int = 0,
    axes: Sequence[int] = (1, 2),
    progress: Callable[[float], None] | None = None,
) -> tuple[Path, int]:
    """The excitation (``spec``, seeded per axis from ``seed``) on ``axes`` of the
    emulated rig ``rig`` (other axes at 0 V), recorded to ``path`` (.blf or .log);
    returns (path, periods). Lockstep, in this process, through the bus sides
    (module docstring)."""
    p = Path(path)
    if p.suffix.lower() not in (".blf", ".log"):
        raise UserError(f"recording {str(p)!r}: must end in .blf or .log")
    spec = spec or ExcitationSpec()
    cfg = apply_overrides(cfg, {"emulator.clock": "lockstep", "controller.clock": "lockstep"})
    period = cfg.timing.period_s
    codec = Codec(cfg.bus.dbc, check_crc=cfg.bus.crc_check)
    ctl = ControllerIO(cfg, codec)
    ctl.driving = True  # an "enable" signal carries 1: the amplifiers follow
    mid = spec.mid_m
    station = Station(StationParams(rig=rig or RigParams()), plant="physics",
                      seed=cfg.emulator.seed, start_pos_m=(mid, mid), pressurised=True)
    log = io.StringIO()
    core = EmulatorCore(cfg, log=log, station=station)
    vendor = vendor_dbc(cfg)
    side = VendorSide(cfg, codec, log, lockstep=True) if vendor else TwinrigSide(codec)
    seeds = np.random.SeedSequence(seed).spawn(2)
    exc = {a: Excitation(spec, period, int(seeds[a - 1].generate_state(1)[0])) for a in axes}
    limit = round((3.0 * spec.nominal_s() + 20.0) / period)
    t = 0.0
    k = 0
    with can.Logger(str(p)) as writer:

        def answers() -> None:
            for msg in side.encode(core.outbox):
                msg.timestamp = t
                writer.on_message_received(msg)
                ctl.receive(msg)
            core.outbox.clear()

        core.publish_samples()
        answers()
        while not all(e.done for e in exc.values()) and k < limit:
            pos = {}
            for a in (1, 2):
                r = ctl.position(a)
                pos[a] = math.nan if r is None else r.value
            v1, v2 = (exc[a].command(pos[a]) if a in exc else 0.0 for a in (1, 2))
            tick = ctl.tick_message(k)
            msgs = ([] if tick is None else [tick]) + ctl.command_messages(v1, v2, k)
            for msg in msgs:
                msg.timestamp = t + 1e-4  # the controller's compute time after the sample
                writer.on_message_received(msg)
                frame = side.decode(msg)
                if isinstance(frame, DacCommand) and tick is None:
                    frame = replace(frame, tick_lo=k & 0xFFFF)  # no tick on this map
                if frame is not None:
                    core.on_frame(frame)
            if tick is None:
                core.on_frame(Tick(k, round(period * 1e6)))
            if not core.lockstep_ready():
                raise RuntimeError(f"the emulated rig did not take the commands of period {k}: "
                                   f"{log.getvalue().strip()}")
            core.lockstep_advance()
            k += 1
            t = k * period
            answers()
            if progress is not None and k % 200 == 0:
                progress(min(1.0, k * period / spec.nominal_s()))
    return p, k
