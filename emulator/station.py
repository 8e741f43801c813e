"""The emulated test platform: both axes, their power units, amplifiers, PLC I/O and DAQ.

This is what sits behind the bus in the emulator process (and in-process in
`twinrig simulate`): raw DAC codes in, raw ADC counts and PLC digital inputs
out, advanced in 1 ms I/O ticks. Pure: no clock, no I/O.

Order inside one tick (t -> t + 1 ms): PLC scan if due (latch inputs, apply
the output image to motors, unloading valves and amplifier enables), each
amplifier passes its held command to its valve (or 0 V when disabled or when
its command watchdog expired), the physics advances 1 ms with that input
held, then the ADC scans if due.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from emulator.daq import AdcSample, AxisDaq, DaqParams, dac_volts
from emulator.params import RigParams
from emulator.plc import AxisReading, Plc, PlcInputs, PlcOutputs, PlcParams, all_on
from emulator.valve import Amplifier
from paper.names import fmu_path, plant_error
from runtime.plant_fmu import FmuMap

if TYPE_CHECKING:
    from emulator.model import AxisState, RigModel

IO_TICK_S = 1.0e-3


@dataclass(frozen=True)
class StationParams:
    rig: RigParams = field(default_factory=RigParams)
    daq: DaqParams = field(default_factory=DaqParams)
    plc: PlcParams = field(default_factory=PlcParams)
    command_timeout_s: float | None = 0.015  # amplifier watchdog (3 control periods)
    load_force_n: tuple[float, float] = (0.0, 0.0)  # external force per rod, + opposes extension
    fmu: FmuMap = field(default_factory=FmuMap)  # an FMU plant's variables ([plant.fmu])

    def __post_init__(self) -> None:
        if self.command_timeout_s is not None and not self.command_timeout_s > 0.0:
            raise ValueError(
                f"StationParams.command_timeout_s must be > 0 or None, "
                f"got {self.command_timeout_s!r}"
            )


class Station:
    def __init__(
        self,
        params: StationParams | None = None,
        plant: str = "physics",
        seed: int = 0,
        start_pos_m: tuple[float, float] = (0.01, 0.01),
        pressurised: bool = False,
    ) -> None:
        bad_plant = plant_error(plant)
        if bad_plant:
            raise ValueError(bad_plant)
        self.params = params or StationParams()
        self.plant = plant
        # imported here: the physics loads numba (~0.2 s), an FMU plant fmpy, which the
        # arx plant and a controller-side import of StationParams
        # (twinrig.closedloop.RunSpec) should not pay for
        self.rig: RigModel
        fmu = fmu_path(plant)
        if plant == "physics":
            from emulator.rig import Rig  # numba, see above

            self.rig = Rig(self.params.rig, start_pos_m=start_pos_m, pressurised=pressurised)
        elif fmu is not None:
            from emulator.fmu_rig import FmuRig  # fmpy, see above

            self.rig = FmuRig(fmu, self.params.fmu, self.params.rig, start_pos_m=start_pos_m,
                              pressurised=pressurised)
        else:
            from emulator.arx_rig import ArxRig  # the ARX plant, see above

            self.rig = ArxRig(self.params.rig, start_pos_m=start_pos_m, pressurised=pressurised)
        for i, f in enumerate(self.params.load_force_n):
            self.rig.set_load_force(i + 1, f)
        # one noise stream per axis: what one axis reads never shifts the other's noise
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2)]
        self.daq = [
            AxisDaq(self.params.daq, rngs[i - 1], self.params.rig.axis(i).stroke_m) for i in (1, 2)
        ]
        self.amps = [Amplifier(timeout_s=self.params.command_timeout_s) for _ in (1, 2)]
        self.plc = Plc(self.params.plc)
        self._pump_tripped = [False, False]  # motor overload tripped (a fault)
        self._out = PlcOutputs()  # DO image driving the hardware now
        self._valve_v = [self.rig.valve_input_v(1), self.rig.valve_input_v(2)]
        self._pending: list[tuple[float, float, float, float, float] | None] = [None, None]
        self._fusable = self.params.daq.scan_rate_hz >= 1.0 / IO_TICK_S - 1e-9
        self.t_s = 0.0
        self.ticks = 0
        if pressurised:

            self.plc.write_outputs(all_on())
        self._scan_plc()
        self._sample()

    # ---- inputs (the bus side) ----
    def write_dac(self, axis: int, code: int) -> None:
        """A DAC command from the controller, at the current time."""
        self.amps[axis - 1].command(dac_volts(code), self.t_s)

    def write_outputs(self, outputs: PlcOutputs) -> None:
        """A DO image from the supervisor; applied at the next PLC scan (and
        feeding the I/O modules' communication watchdog, if configured)."""
        self.plc.write_outputs(outputs, self.t_s)

    def set_pump_trip(self, axis: int, tripped: bool) -> None:
        """Motor overload trip (a fault): the motor stops whatever the contactor output.

        Acts at once; once cleared the motor follows its contactor again.
        """
        self._pump_tripped[axis - 1] = tripped
        self._apply(self._out)

    def set_position_fault(self, axis: int, fault: Callable[[float, float], float] | None) -> None:
        """Position-sensor fault: (scan time, true position) -> sensed position, or None."""
        self.daq[axis - 1].pos_fault = fault

    def set_supply_sensor_fault(self, axis: int,
                                fault: Callable[[float, float], float] | None) -> None:
        """Supply-transducer fault: (scan time, true supply) -> sensed supply, or None."""
        self.daq[axis - 1].ps_fault = fault

    def set_amp_trip(self, axis: int, tripped: bool) -> None:
        """Amplifier internal trip (a fault): 0 V out from the next tick, its "enabled"
        contact open at the next PLC scan; cleared, it follows its enable again."""
        self.amps[axis - 1].tripped = tripped
        self.plc.amp_tripped[axis - 1] = tripped

    def set_amp_hard_over(self, axis: int, volts: float | None) -> None:
        """Amplifier output stage failed (a fault): `volts` at the valve from the next
        tick whatever the command, the enable and the watchdog; None: healthy."""
        self.amps[axis - 1].hard_over_v = volts

    def press_estop(self, pressed: bool = True) -> None:
        self.plc.estop_pressed = pressed
        if pressed:  # the e-stop relay acts at once, not at the next scan
            self._apply(PlcOutputs())

    # ---- time ----
    def tick(self) -> None:
        """Advance one 1 ms I/O tick."""
        self.advance_ticks(1)

    def run(self, duration_s: float) -> None:
        self.advance_ticks(round(duration_s / IO_TICK_S))

    def advance_ticks(self, n: int) -> None:
        """Advance n I/O ticks; the same result as n calls of the tick order above.

        Consecutive ticks in which nothing but the physics happens (no PLC scan
        due, amplifier outputs unchanged) are integrated in one call; with the
        ADC scanning every tick only the last scan before a read is ever seen,
        so skipping the conversion of the others changes nothing.
        """
        fuse = self._fusable
        while n > 0:
            if self.plc.due(self.t_s):
                self._scan_plc()
            for i in (1, 2):
                v = self.amps[i - 1].output_v(self.t_s)
                if v != self._valve_v[i - 1]:
                    self._valve_v[i - 1] = v
                    self.rig.set_valve_input(i, v)
            k = 1
            if fuse and n > 1:
                k = n
                # stop before the next PLC scan
                k = min(k, max(1, math.ceil((self.plc.next_scan_t - self.t_s) / IO_TICK_S - 1e-9)))
                # and before an amplifier's output would change (watchdog expiry)
                while k > 1 and any(
                    self.amps[i].output_v(self.t_s + (k - 1) * IO_TICK_S) != self._valve_v[i]
                    for i in (0, 1)
                ):
                    k = max(1, k // 2)
            self.rig.advance(k * IO_TICK_S)
            self.ticks += k
            self.t_s = self.ticks * IO_TICK_S
            self._sample()
            n -= k

    # ---- outputs (the bus side) ----
    def read_adc(self, axis: int) -> AdcSample:
        pending = self._pending[axis - 1]
        if pending is not None:  # quantise and add noise only for scans someone reads
            self._pending[axis - 1] = None
            self.daq[axis - 1].convert(*pending)
        return self.daq[axis - 1].held

    def read_inputs(self) -> PlcInputs:
        return self.plc.inputs

    def truth(self, axis: int) -> AxisState:
        """The physical state (for traces and tests; the controller never sees it)."""
        return self.rig.axis_state(axis)

    def valve_input_v(self, axis: int) -> float:
        return self.rig.valve_input_v(axis)

    # ---- internals ----
    def _readings(self, axis: int) -> AxisReading:
        s = self.rig.axis_state(axis)
        return AxisReading(s.pos_m, s.ps_pa, s.motor_speed, self.params.rig.axis(axis).stroke_m)

    def _scan_plc(self) -> None:
        self._apply(self.plc.scan(self.t_s, self._readings(1), self._readings(2)))

    def _apply(self, out: PlcOutputs) -> None:
        self._out = out
        trip = self._pump_tripped
        self.rig.set_supply(1, out.motor_1 and not trip[0], out.unload_closed_1)
        self.rig.set_supply(2, out.motor_2 and not trip[1], out.unload_closed_2)
        self.amps[0].enabled = out.amp_enable_1
        self.amps[1].enabled = out.amp_enable_2

    def _sample(self) -> None:
        # The scan's inputs are captured at scan time (sample-and-hold); converting them
        # to counts (noise, quantisation) is deferred to read_adc: same result, less work.
        for i in (1, 2):
            if self.daq[i - 1].scan_due(self.t_s):
                self._pending[i - 1] = (self.t_s, *self.rig.sensed(i))
