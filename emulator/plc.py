"""The PLC's digital I/O (S7-300 with S7-321 DI and S7-322 DO modules, Section 5.1).

The PLC runs a cyclic program: at the start of each scan it latches its
inputs, at the end it writes its outputs. Here, outputs are what the
supervisor last wrote (over the bus) and are applied to the rig once per
scan; inputs are latched from the rig once per scan. So a command reaches
the hardware, and a change reaches the supervisor, with up to one scan of
delay, as on the real PLC.

Hard-wired safety, as an e-stop relay does it regardless of the program:
while the e-stop is pressed, both motor contactors open, both unloading
valves de-energise (open: supply drains to tank) and both valve amplifiers
are disabled.

Communication watchdog of the I/O modules (``PlcParams.io_timeout_s``), as a
fieldbus I/O device has one: armed by the first DO image written with its
time (a valid PLC_DO frame); no image for ``io_timeout_s`` -> at the next
scan the outputs go to their substitute values, all off (contactors open,
unloading valves open, amplifiers disabled: the same image as the e-stop),
and stay there (passivated) until the master acknowledges with an image that
switches everything off; from then on the outputs follow the DO images again.
The acknowledgement matters: the images a sender had queued while the bus was
blocked (a babbling node) come out afterwards and would switch the rig back on
for a moment; its safe-state image comes after them. ``None``: no watchdog
(in-process stations, lockstep runs without a supervisor: never armed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class PlcOutputs:
    """DO image: what the supervisor commands."""

    motor_1: bool = False
    motor_2: bool = False
    unload_closed_1: bool = False  # energised 2/2 valve = closed = pressure builds
    unload_closed_2: bool = False
    amp_enable_1: bool = False
    amp_enable_2: bool = False


@dataclass(frozen=True)
class PlcInputs:
    """DI image: what the supervisor reads."""

    pump_running_1: bool = False
    pump_running_2: bool = False
    pressure_ok_1: bool = False
    pressure_ok_2: bool = False
    limit_min_1: bool = False
    limit_max_1: bool = False
    limit_min_2: bool = False
    limit_max_2: bool = False
    estop: bool = False
    amp_enabled_1: bool = False
    amp_enabled_2: bool = False


@dataclass(frozen=True)
class PlcParams:
    scan_s: float = 0.010  # S7-315 cycle with a small program, typical
    pump_running_speed: float = 0.9  # fraction of rated speed for "pump running"
    pressure_on_pa: float = 4.0e6  # supply pressure switch, rising
    pressure_off_pa: float = 3.5e6  # falling (hysteresis)
    limit_margin_m: float = 0.001  # limit switches 1 mm before each end
    io_timeout_s: float | None = None  # I/O communication watchdog; None: none

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scan_s) and 0.0 < self.scan_s <= 1.0):
            raise ValueError(f"PlcParams.scan_s must be in (0, 1] s, got {self.scan_s!r}")
        if not self.pressure_off_pa < self.pressure_on_pa:
            raise ValueError("PlcParams.pressure_off_pa must be below pressure_on_pa")
        if self.io_timeout_s is not None and not self.io_timeout_s > 0.0:  # NaN too
            raise ValueError(f"PlcParams.io_timeout_s must be > 0 or None, "
                             f"got {self.io_timeout_s!r}")


@dataclass(frozen=True)
class AxisReading:
    pos_m: float
    ps_pa: float
    motor_speed: float
    stroke_m: float


class Plc:
    def __init__(self, params: PlcParams | None = None) -> None:
        self.params = params or PlcParams()
        self.commanded = PlcOutputs()  # last DO image written by the supervisor
        self.applied = PlcOutputs()  # DO image currently driving the hardware
        self.inputs = PlcInputs()
        self.estop_pressed = False
        # an amplifier's internal trip (a fault): its "enabled" contact to the DI opens
        self.amp_tripped = [False, False]
        self._next_scan_t = 0.0
        self._last_write_t: float | None = None  # the watchdog is armed once this is set
        self.io_timed_out = False  # outputs at their substitute values (watchdog)
        self._acknowledged = False  # an all-off image came since the timeout

    def write_outputs(self, outputs: PlcOutputs, t_s: float | None = None) -> None:
        """A DO image; ``t_s`` (the time it came over the bus) arms and feeds
        the communication watchdog."""
        self.commanded = outputs
        if t_s is not None:
            self._last_write_t = t_s
            if self.io_timed_out and outputs == PlcOutputs():
                self._acknowledged = True

    def due(self, t_s: float) -> bool:
        return t_s + 1e-12 >= self._next_scan_t

    @property
    def next_scan_t(self) -> float:
        return self._next_scan_t

    def scan(self, t_s: float, ax1: AxisReading, ax2: AxisReading) -> PlcOutputs:
        """One PLC cycle: latch inputs, compute the output image. Returns the applied outputs."""
        p = self.params
        self._next_scan_t = t_s + p.scan_s
        prev = self.inputs

        def pressure_ok(ps: float, was_ok: bool) -> bool:
            return ps > (p.pressure_off_pa if was_ok else p.pressure_on_pa)

        last, timeout = self._last_write_t, p.io_timeout_s
        if timeout is not None and last is not None and t_s - last > timeout + 1e-12:
            if not self.io_timed_out:
                self._acknowledged = False
            self.io_timed_out = True
        elif self.io_timed_out and self._acknowledged:
            self.io_timed_out = False
        self.applied = (PlcOutputs() if self.estop_pressed or self.io_timed_out
                        else self.commanded)
        self.inputs = PlcInputs(
            pump_running_1=ax1.motor_speed >= p.pump_running_speed,
            pump_running_2=ax2.motor_speed >= p.pump_running_speed,
            pressure_ok_1=pressure_ok(ax1.ps_pa, prev.pressure_ok_1),
            pressure_ok_2=pressure_ok(ax2.ps_pa, prev.pressure_ok_2),
            limit_min_1=ax1.pos_m <= p.limit_margin_m,
            limit_max_1=ax1.pos_m >= ax1.stroke_m - p.limit_margin_m,
            limit_min_2=ax2.pos_m <= p.limit_margin_m,
            limit_max_2=ax2.pos_m >= ax2.stroke_m - p.limit_margin_m,
            estop=self.estop_pressed,
            amp_enabled_1=self.applied.amp_enable_1 and not self.amp_tripped[0],
            amp_enabled_2=self.applied.amp_enable_2 and not self.amp_tripped[1],
        )
        return self.applied


def all_on() -> PlcOutputs:
    """Outputs of a pressurised, enabled rig (what the supervisor's sequence ends with)."""
    return replace(
        PlcOutputs(),
        motor_1=True,
        motor_2=True,
        unload_closed_1=True,
        unload_closed_2=True,
        amp_enable_1=True,
        amp_enable_2=True,
    )
