"""The closed loop in one process: the controller process's core against the
emulator process's core, joined by an in-process bus side; no bus, no clock.

The same per-period code as the processes over a bus, so a lockstep run over
Zenoh or SocketCAN is this run bit for bit by construction. Every control
period k (the paper's 5 ms unless ``period_s`` says otherwise), as the
lockstep controller does it:

1. read the samples answering period k-1 (the initial sample for k = 0): the
   held ADC counts of both axes (what the PCI-1710 delivers), in metres and
   pascals on the controller side;
2. :meth:`ControllerCore.step`: the law, the reference, the row;
3. the valve commands as DAC codes (PCI-1723) and TICK k go to
   :class:`EmulatorCore`, which writes them, runs the station's 1 ms I/O
   ticks of one period and answers with the new samples (and the truth row).

The caller passes the identified models (twinrig.experiments identifies each
axis first: FFRLS on the paper's 7 V step, through the same DAQ); the MRADIC
reference model and filter are built from them, as in the paper.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from bus.messages import NO_TICK, AdcPressures, AdcSample, DacCommand, Tick
from controller.process.core import TRACE_COLUMNS, ControllerCore
from controller.run import ControlSpec
from emulator.daq import dac_code, position_from_counts, pressure_from_counts
from emulator.fault_schedule import PlantFaultSchedule
from emulator.plant_faults import PlantFault
from emulator.process.core import TRUTH_COLUMNS, EmulatorCore
from emulator.station import Station, StationParams
from paper.arx import PAPER_PERIOD_S
from runtime.config import Config, load_config
from runtime.faults import ProcessFaults, RunClock

PERIOD_S = PAPER_PERIOD_S  # the default control period: the paper's (Table 1 is discrete at it)
#: The columns of a run's trace, first those every run has (the controller's
#: measurements and law internals, the emulator's truth), in this order.
INPROCESS_COLUMNS = (
    "t_s", "r_m", "r_ref_m", "y1_m", "y2_m", "y1_true_m", "y2_true_m", "v1_v", "v2_v",
    "u_e_v", "u_c1_v", "u_c2_v", "sync_error_m", "track_error1_m", "track_error2_m",
    "d1_mr", "d1_mrbr", "d1_ml", "d1_mlbl", "d2_mr", "d2_mrbr", "d2_ml", "d2_mlbl",
    "p1_ax1_pa", "p2_ax1_pa", "p1_ax2_pa", "p2_ax2_pa")
#: The emulator's truth columns joined into the controller's trace, by tick.
TRUTH_JOIN = ("y1_true_m", "y2_true_m", "p1_ax1_pa", "p2_ax1_pa", "p1_ax2_pa", "p2_ax2_pa",
              "valve1_v", "valve2_v")
#: The joined trace's columns: INPROCESS_COLUMNS, then the controller's other
#: columns, then the rest of the truth.
JOINED_COLUMNS = (*INPROCESS_COLUMNS,
                  *[c for c in (*TRACE_COLUMNS, *TRUTH_JOIN) if c not in INPROCESS_COLUMNS])


@dataclass(frozen=True)
class RunSpec(ControlSpec):
    """A run in one process: what the controller runs, and the emulated station."""

    station: StationParams = field(default_factory=StationParams)


@dataclass
class RunResult:
    spec: RunSpec
    trace: dict[str, np.ndarray]
    metrics: dict[str, Any]


@cache
def _emulator_config(period_s: float = PERIOD_S) -> Config:
    """The emulator core's settings in one process: lockstep, the defaults at the
    control period ``period_s``."""
    return load_config(None, {"emulator.clock": "lockstep", "timing.period_s": period_s})


class InProcessLink:
    """The bus side that joins the two cores in one process: typed frames handed
    over directly, the controller's side of the DAQ (counts to SI units, volts
    to DAC codes) done with the DAQ's own models."""

    def __init__(self, emulator: EmulatorCore) -> None:
        self.emulator = emulator
        self._period_us = round(emulator.period_s * 1e6)
        self._seq = 0
        self._pos: dict[int, float] = {}
        self._pressures: dict[int, tuple[float, float]] = {}
        emulator.publish_samples()  # the initial sample (TICK_LO = NO_TICK)
        self._collect(NO_TICK)

    def _collect(self, tick_lo: int) -> None:
        for frame in self.emulator.outbox:
            if isinstance(frame, AdcSample) and frame.tick_lo == tick_lo:
                self._pos[frame.axis] = position_from_counts(frame.pos_counts)
            elif isinstance(frame, AdcPressures) and frame.tick_lo == tick_lo:
                self._pressures[frame.axis] = (pressure_from_counts(frame.p1_counts),
                                               pressure_from_counts(frame.p2_counts))
        self.emulator.outbox.clear()

    def positions(self) -> tuple[float, float]:
        return self._pos[1], self._pos[2]

    def pressures(self) -> tuple[float, float, float, float]:
        (p11, p21), (p12, p22) = self._pressures[1], self._pressures[2]
        return p11, p21, p12, p22

    def command(self, k: int, v1: float, v2: float) -> None:
        """Period k's commands and TICK k; the emulator answers at once."""
        tick_lo = k & 0xFFFF
        emu = self.emulator
        emu.on_frame(DacCommand(1, dac_code(v1), self._seq & 0xFF, tick_lo))
        emu.on_frame(DacCommand(2, dac_code(v2), (self._seq + 1) & 0xFF, tick_lo))
        self._seq += 2
        emu.on_frame(Tick(k, self._period_us))
        if not emu.lockstep_ready():  # pragma: no cover - both commands were just given
            raise RuntimeError(f"the emulator core is not ready for period {k}")
        emu.lockstep_advance()
        self._collect(tick_lo)


def run(
    spec: RunSpec,
    theta1: tuple[float, ...],
    theta2: tuple[float, ...],
    progress: Callable[[float], None] | None = None,
    plant_faults: Sequence[PlantFault] = (),
    period_s: float = PERIOD_S,
) -> RunResult:
    """One run; ``plant_faults`` (disturbances, wear, faults of the plant) are
    applied on the run's time by the emulator core, as the emulator process
    applies a fault scenario's. ``period_s``: the control period (whole ms,
    1..20 ms), which the models (and ``spec.law``, if given) are discrete at."""
    core = ControllerCore(spec, theta1, theta2, period_s)
    station = Station(spec.station, plant=spec.plant, seed=spec.seed,
                      start_pos_m=core.start_reference(), pressurised=True)
    faults = None
    if plant_faults:
        faults = ProcessFaults("emulator", RunClock(lambda: station.t_s),
                               plant=PlantFaultSchedule(list(plant_faults), seed=spec.seed))
    emulator = EmulatorCore(_emulator_config(period_s), log=io.StringIO(), faults=faults,
                            station=station, want_truth=True)
    link = InProcessLink(emulator)
    n = core.n
    every = max(1, n // 20)
    for k in range(n):
        y1, y2 = link.positions()
        v1, v2 = core.step(k, y1, y2, link.pressures())
        link.command(k, v1, v2)
        if progress is not None and (k + 1) % every == 0:
            progress((k + 1) / n)
    truth = np.asarray(emulator.truth_rows, dtype=float).reshape(n, len(TRUTH_COLUMNS))
    cols = {name: core.cols[name].copy() for name in TRACE_COLUMNS}
    for j, name in enumerate(TRUTH_COLUMNS):
        if name in TRUTH_JOIN:
            cols[name] = truth[:, j].copy()
    trace = {name: cols[name] for name in JOINED_COLUMNS}
    return RunResult(spec, trace, core.metrics(completed=True))
