"""Recordings for `twinrig fit`: written from a rig, read through the signal map.

Reading (:func:`read_recording`): a BLF or candump log (python-can's
``LogReader``), or a run folder holding one, decoded with the config's DBC
and ``[signals]`` (the roles ``command_axN``, ``position_axN`` and, where
mapped, ``p1_axN`` / ``p2_axN``; units to SI as the controller converts them).
Everything goes on the plant's 1 ms tick grid, from the first command: a
command acts from the tick nearest its time stamp and is held (as a DAC holds
its last code) until the next, through lost frames; a sample is the plant's
state at the tick nearest its time stamp; ticks without a sample carry no
residual (a control period without any is counted as a gap). The time of a
frame is its time stamp, except in a lockstep recording (it holds the
``tick`` role's frames, e.g. `twinrig experiment --record` in lockstep, whose
wall-clock stamps say nothing of the plant's time): there a command of tick k
acts at k periods, a sample that echoes tick k (``position_tick_axN``,
``pressure_tick_axN``) is the state one period later, the initial samples
(echo 0xFFFF) at 0.

Writing (:func:`record_emulated`): the excitation against the emulated rig in
one process, lockstep, through the real bus sides (the controller's
``ControllerIO`` encodes the commands through the signal map, the emulator's
bus side answers with the rig's sample messages), every frame written to the
log with its virtual time as its time stamp: the frames a recording of that
rig over the bus holds. :func:`record_bus`: the same excitation on a rig over
a bus, realtime.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np

from bus.codec import Codec
from bus.messages import DacCommand, Tick
from bus.transport import open_bus
from controller.process.bus_side import ControllerIO
from emulator.params import RigParams
from emulator.process.bus_side import TwinrigSide, VendorSide
from emulator.process.core import EmulatorCore
from emulator.station import Station, StationParams
from runtime.clock import PeriodicTimer
from runtime.common import RuntimeFailure
from runtime.config import Config, apply_overrides, vendor_dbc
from runtime.output import UserError
from runtime.signalplan import resolve
from twinrig.twin.excitation import Excitation, ExcitationSpec

RECORDING_SUFFIXES = (".blf", ".log", ".asc")
MIN_PERIODS = 200  # 1 s at 5 ms: less determines nothing
TICK_S = 0.001  # the plant's I/O tick (emulator.station.IO_TICK_S)
NO_ECHO = 0xFFFF
SETTLE_S = 1.0  # the emulated rig stands still this long before the record


class RecordingError(UserError):
    """A recording `twinrig fit` cannot use (one line)."""


@dataclass(frozen=True)
class AxisRecord:
    """One axis on the 1 ms tick grid: ``volts[i]`` held over tick i, ``pos_m[i]``
    (NaN: no sample) the state at its start; pressures NaN where not recorded."""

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
    tick_s: float
    """The grid's step (the plant's 1 ms tick)."""
    period_s: float
    """The control period: the median spacing of the commands."""
    axes: dict[int, AxisRecord]
    frames: int
    gaps: int
    """Control periods without a position sample, summed over the axes."""
    lockstep: bool

    @property
    def n(self) -> int:
        return len(next(iter(self.axes.values())).pos_m)


def find_log(path: Path) -> Path:
    """``path`` itself, or the one recording in a run folder."""
    if path.is_dir():  # a run folder also holds the processes' text logs (*.log)
        logs = sorted(p for p in path.iterdir()
                      if p.suffix.lower() in RECORDING_SUFFIXES and _frames_file(p))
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


def _frames_file(p: Path) -> bool:
    """A BLF file, or a text log whose first line is a frame (candump: ``(stamp) ...``;
    ASC: ``date ...``)."""
    if p.suffix.lower() == ".blf":
        return True
    try:
        with p.open(errors="replace") as fh:
            first = fh.readline().strip()
    except OSError:
        return False
    return first.startswith("(") if p.suffix.lower() == ".log" else first.startswith("date")


class _Unwrap:
    """A 16-bit tick echo unwrapped in recording order."""

    def __init__(self) -> None:
        self.k: int | None = None

    def __call__(self, raw: int) -> int:
        self.k = raw if self.k is None else self.k + (raw - self.k) % 0x10000
        return self.k


def read_recording(path: str | Path, cfg: Config) -> Recording:
    """The recording at ``path`` on the tick grid (see the module docstring)."""
    log = find_log(Path(path))
    codec = Codec(cfg.bus.dbc, check_crc=cfg.bus.crc_check)
    sm = cfg.signals
    errors: list[str] = []
    plan = resolve(sm, codec, errors, cfg.source)
    if errors:
        raise RecordingError(errors[0])
    roles: dict[int, list[tuple[str, str]]] = {}  # frame id -> (role, signal)
    echo: dict[int, str] = {}  # frame id -> its tick echo signal
    for axis in (1, 2):
        for role in (f"command_ax{axis}", f"position_ax{axis}", f"p1_ax{axis}", f"p2_ax{axis}"):
            split = sm.split(role)
            if split is not None:
                fid = codec.frame_id(split[0])
                roles.setdefault(fid, []).append((role, split[1]))
                tick_role = {"command": None, "position": f"position_tick_ax{axis}"}.get(
                    role.split("_")[0], f"pressure_tick_ax{axis}")
                tick = sm.split(tick_role) if tick_role else None
                if tick is not None and tick[0] == split[0]:
                    echo[fid] = tick[1]
                elif role.startswith("command") and sm.command_tick and \
                        sm.command_tick in codec.signal_names(split[0]):
                    echo[fid] = sm.command_tick
    tick_split = sm.split("tick")
    tick_id = codec.frame_id(tick_split[0]) if tick_split is not None else None
    series: dict[str, list[tuple[float, float]]] = {}
    echoes: dict[str, list[int]] = {}
    frames = 0
    lockstep = False
    try:
        with can.LogReader(str(log)) as reader:
            for msg in reader:
                frames += 1
                if msg.is_extended_id or msg.is_error_frame:
                    continue
                if msg.arbitration_id == tick_id:
                    lockstep = True
                wanted = roles.get(msg.arbitration_id)
                if wanted is None:
                    continue
                d = codec.try_decode(msg)
                if d is None:
                    continue
                e = echo.get(msg.arbitration_id)
                for role, sig in wanted:
                    value = float(d.values[sig])
                    lin = plan.scalings.get(role)
                    if lin is not None:
                        value = value * lin.factor + lin.offset
                    series.setdefault(role, []).append((float(msg.timestamp), value))
                    echoes.setdefault(role, []).append(-1 if e is None else int(d.raw[e]))
    except (OSError, ValueError, EOFError) as exc:
        raise RecordingError(f"{log}: cannot read the recording: {exc}") from None
    missing = [r for a in (1, 2) for r in (f"command_ax{a}", f"position_ax{a}")
               if r not in series]
    present = [a for a in (1, 2) if f"command_ax{a}" in series and f"position_ax{a}" in series]
    if not present:
        raise RecordingError(
            f"{log}: no frame maps to {' / '.join(missing)} through the config's [signals] "
            f"(DBC {Path(cfg.bus.dbc).name}); is this the rig's recording and its config?")
    if lockstep and any(v < 0 for vs in echoes.values() for v in vs):
        lockstep = False  # a lockstep recording without the echoes: its stamps it is
    period = cfg.timing.period_s
    if lockstep:
        times = _lockstep_times(series, echoes, period)
    else:
        times = {role: np.array([t for t, _ in v]) for role, v in series.items()}
        steps = np.diff(times[f"command_ax{present[0]}"])
        steps = steps[steps > 0]
        if len(steps) == 0:
            raise RecordingError(f"{log}: the command frames carry no time stamps")
        period = float(np.median(steps))
    cmd_t = times[f"command_ax{present[0]}"]
    periods = round((float(cmd_t.max()) - float(cmd_t.min())) / period) + 1
    if periods < MIN_PERIODS:
        raise RecordingError(f"{log}: {periods} control periods of commands: too short to fit "
                             f"(at least {MIN_PERIODS})")
    t0 = float(cmd_t.min())
    per = max(1, round(period / TICK_S))
    last = max(float(times[f"{kind}_ax{a}"].max()) for a in present
               for kind in ("command", "position"))
    n = round((last - t0) / TICK_S) + 1  # to the last command or sample
    axes: dict[int, AxisRecord] = {}
    gaps = 0
    for axis in present:
        def grid(role: str) -> np.ndarray:
            return _sampled(times.get(role), series.get(role, []), t0, n)

        pos = grid(f"position_ax{axis}")
        seen = np.isfinite(pos[: n - n % per].reshape(-1, per)).any(axis=1)
        gaps += int((~seen).sum())
        volts = _held(times[f"command_ax{axis}"], series[f"command_ax{axis}"], t0, n)
        axes[axis] = AxisRecord(volts, pos, grid(f"p1_ax{axis}"), grid(f"p2_ax{axis}"))
    return Recording(str(log), TICK_S, period, axes, frames, gaps, lockstep)


def _lockstep_times(series: dict[str, list[tuple[float, float]]],
                    echoes: dict[str, list[int]], period: float) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for role, values in echoes.items():
        unwrap = _Unwrap()
        ts = []
        command = role.startswith("command")
        for raw in values:
            if not command and raw == NO_ECHO and unwrap.k is None:
                ts.append(0.0)  # the initial sample, before any tick
                continue
            k = unwrap(raw)
            ts.append(k * period if command else (k + 1) * period)
        out[role] = np.array(ts)
    assert set(out) == set(series)
    return out


def _sampled(times: np.ndarray | None, samples: Sequence[tuple[float, float]], t0: float,
             n: int) -> np.ndarray:
    """Each sample at the tick nearest its time (the newest of a tick wins); NaN elsewhere."""
    out = np.full(n, np.nan)
    if times is None or not samples:
        return out
    values = np.array([v for _, v in samples])
    i = np.rint((times - t0) / TICK_S).astype(int)
    ok = (i >= 0) & (i < n)
    out[i[ok]] = values[ok]
    return out


def _held(times: np.ndarray, samples: Sequence[tuple[float, float]], t0: float,
          n: int) -> np.ndarray:
    """The command acting over each tick: the newest from the tick nearest its time on."""
    values = np.array([v for _, v in samples])
    i = np.rint((times - t0) / TICK_S).astype(int)
    order = np.argsort(i, kind="stable")
    i, values = i[order], values[order]
    idx = np.searchsorted(i, np.arange(n), side="right") - 1
    return np.where(idx >= 0, values[np.clip(idx, 0, None)], 0.0)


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
    station.run(SETTLE_S)  # the rig stands still before the record (its chambers settle)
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


def record_bus(
    cfg: Config,
    path: str | Path,
    url: str,
    spec: ExcitationSpec | None = None,
    seed: int = 0,
    axes: Sequence[int] = (1, 2),
    progress: Callable[[float], None] | None = None,
    ready_s: float = 5.0,
) -> tuple[Path, int]:
    """The excitation on a rig over the bus ``url`` (realtime, the control period of
    ``cfg`` on a timerfd): the controller's bus side (``ControllerIO``, the
    config's DBC and ``[signals]``) sends the commands (and the controller's
    heartbeat where mapped) and reads the positions; every frame sent and
    received is written to ``path``. Ends with 0 V on both axes. A rig that sends
    no positions within ``ready_s``, or stops sending them for 0.1 s, ends it
    with :class:`runtime.common.RuntimeFailure`."""
    p = Path(path)
    if p.suffix.lower() not in (".blf", ".log"):
        raise UserError(f"recording {str(p)!r}: must end in .blf or .log")
    spec = spec or ExcitationSpec()
    period = cfg.timing.period_s
    codec = Codec(cfg.bus.dbc, check_crc=cfg.bus.crc_check)
    ctl = ControllerIO(cfg, codec)
    seeds = np.random.SeedSequence(seed).spawn(2)
    exc = {a: Excitation(spec, period, int(seeds[a - 1].generate_state(1)[0])) for a in axes}
    limit = round((3.0 * spec.nominal_s() + 20.0) / period)
    bus = open_bus(url)
    k = 0
    try:
        with can.Logger(str(p)) as writer, PeriodicTimer(period) as timer:

            def drain() -> None:
                while (msg := bus.recv(timeout=0.0)) is not None:
                    writer.on_message_received(msg)
                    ctl.receive(msg)

            def send(msgs: Sequence[can.Message | None]) -> None:
                for msg in msgs:
                    if msg is None:
                        continue
                    msg.timestamp = time.time()
                    bus.send(msg)
                    writer.on_message_received(msg)

            end = time.monotonic() + ready_s
            while not all(ctl.position(a) is not None for a in (1, 2)):
                if time.monotonic() > end:
                    raise RuntimeFailure(f"no position frames of both axes from the rig on "
                                         f"{url} within {ready_s:g} s")
                msg = bus.recv(timeout=0.05)
                if msg is not None:
                    writer.on_message_received(msg)
                    ctl.receive(msg)
            send([ctl.heartbeat("RUNNING", 0)])
            timer.start()
            try:
                while not all(e.done for e in exc.values()) and k < limit:
                    timer.read()
                    drain()
                    pos = {}
                    for a in (1, 2):
                        r = ctl.position(a)
                        assert r is not None
                        if time.time() - r.arrival > 0.1:
                            raise RuntimeFailure(f"the rig stopped sending axis {a}'s position "
                                                 f"(none for 0.1 s at period {k})")
                        pos[a] = r.value
                    v1, v2 = (exc[a].command(pos[a]) if a in exc else 0.0 for a in (1, 2))
                    send(ctl.command_messages(v1, v2, k))
                    if k % 20 == 0:
                        send([ctl.heartbeat("RUNNING", k // 20)])
                    k += 1
                    if progress is not None and k % 200 == 0:
                        progress(min(1.0, k * period / spec.nominal_s()))
            finally:
                for _ in range(3):  # the valves centred, whatever ended the run
                    send(ctl.command_messages(0.0, 0.0, k))
                    k += 1
                drain()
    finally:
        bus.shutdown()
    return p, k
