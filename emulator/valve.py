"""Valve input stage: amplifier enable, command watchdog and the dead-zone of Eq. (20).

The dead-zone acts on the input voltage v of the proportional valve
(paper Section 2.2.5):

    u = DZ(v) = m_r (v - b_r)   for v >= b_r
                0               for b_l < v < b_r
                m_l (v - b_l)   for v <= b_l

u is the effective input of the linear valve model, Eq. (17)-(18); it is
normalised by the full-scale input (10 V) into the spool command x_cmd and
clipped to [-1, 1] (the spool cannot open further than its stroke).
"""

from __future__ import annotations

from dataclasses import dataclass

from emulator.params import DeadZone


def deadzone(v: float, dz: DeadZone) -> float:
    """Eq. (20). Inputs on a break-point give 0 (the band is closed on the edges of Eq. (20))."""
    if v >= dz.b_r_v:
        return dz.m_r * (v - dz.b_r_v)
    if v <= dz.b_l_v:
        return dz.m_l * (v - dz.b_l_v)
    return 0.0


def spool_command(v: float, dz: DeadZone, full_scale_v: float) -> float:
    """Normalised spool command x_cmd in [-1, 1] for valve input v."""
    x = deadzone(v, dz) / full_scale_v
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


@dataclass
class Amplifier:
    """Valve amplifier card: passes the DAC voltage when enabled and fed.

    Safety (DESIGN "Safety in the emulated amplifiers"): when no valid command
    has arrived for `timeout_s`, or the amplifier is disabled, the valve sees
    0 V (spool centred by its springs).

    Faults (emulator.plant_faults): `tripped` (an internal trip) gives 0 V too;
    `hard_over_v` (a failed output stage) gives that voltage whatever the
    command, the enable and the watchdog: the failure is past them.
    """

    timeout_s: float | None = 0.015  # three 5 ms control periods; None = no watchdog
    enabled: bool = False
    command_v: float = 0.0
    last_command_t_s: float | None = None
    timed_out: bool = False
    tripped: bool = False
    hard_over_v: float | None = None

    def command(self, volts: float, t_s: float) -> None:
        self.command_v = volts
        self.last_command_t_s = t_s

    def output_v(self, t_s: float) -> float:
        """Voltage at the valve coil input at time t_s."""
        if self.timeout_s is None:
            self.timed_out = False
        elif self.last_command_t_s is None:
            self.timed_out = True
        else:
            self.timed_out = (t_s - self.last_command_t_s) > self.timeout_s
        if self.hard_over_v is not None:
            return self.hard_over_v
        if not self.enabled or self.timed_out or self.tripped:
            return 0.0
        return self.command_v
