"""DAQ cards and sensors, as on the paper's rig (Section 5.1, Table 2).

* ADC, Advantech PCI-1710: 12-bit, here on its 0..10 V unipolar range:
  LSB = 10 V / 4096 = 2.44 mV, code = round(V / LSB) clamped to 0..4095.
  Displacement sensor KTC-200: 0..10 V over 0..200 mm (K_s = 50 V/m, Eq. 19),
  so one count is 200 mm / 4096 = 0.0488 mm; its +-0.05 mm linearity is
  modelled as a smooth bow of that amplitude over the stroke. Pressure
  transducers: 0..10 V over 0..10 MPa (one count = 2.44 kPa).
  Each channel adds seeded Gaussian noise (volts) and an optional offset and
  drift, and is sampled and held at the ADC's scan rate.
* DAC, Advantech PCI-1723: 16-bit over -10..+10 V, LSB = 20 V / 65536 =
  0.305 mV: code = round((V + 10) / LSB) clamped to 0..65535, so code 32768
  is exactly 0 V and full scale is +9.99969 V.

Raw counts and codes are what travel on the bus; SI values exist only on each
side of the card.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final, NamedTuple

import numpy as np

ADC_BITS: Final = 12
ADC_FULL_SCALE_V = 10.0
ADC_LSB_V = ADC_FULL_SCALE_V / 2**ADC_BITS
ADC_MAX_COUNT = 2**ADC_BITS - 1
DAC_BITS: Final = 16
DAC_SPAN_V = 20.0
DAC_LSB_V = DAC_SPAN_V / 2**DAC_BITS
DAC_MAX_CODE = 2**DAC_BITS - 1
POS_SENSOR_V_PER_M = 10.0 / 0.200  # KTC-200: 0..10 V over 200 mm
PRESSURE_SENSOR_V_PER_PA = 10.0 / 10.0e6  # 0..10 V over 0..10 MPa
POS_LSB_M = ADC_LSB_V / POS_SENSOR_V_PER_M
_INV_ADC_LSB = 1.0 / ADC_LSB_V
PRESSURE_LSB_PA = ADC_LSB_V / PRESSURE_SENSOR_V_PER_PA


def adc_counts(volts: float) -> int:
    """Quantise a 0..10 V input: round to the nearest count, clamp to 0..4095 (NaN reads 0)."""
    if math.isnan(volts):
        return 0
    c = round(volts / ADC_LSB_V)
    return 0 if c < 0 else (ADC_MAX_COUNT if c > ADC_MAX_COUNT else int(c))


def position_from_counts(counts: int) -> float:
    """Rod position [m] for an ADC count (the controller side of the card)."""
    return counts * POS_LSB_M


def pressure_from_counts(counts: int) -> float:
    return counts * PRESSURE_LSB_PA


def dac_code(volts: float) -> int:
    """PCI-1723 code for a -10..+10 V output; NaN gives the mid code (0 V)."""
    if math.isnan(volts):
        return 1 << (DAC_BITS - 1)
    c = round((volts + DAC_SPAN_V / 2) / DAC_LSB_V)
    return 0 if c < 0 else (DAC_MAX_CODE if c > DAC_MAX_CODE else int(c))


def dac_volts(code: int) -> float:
    """Output voltage of the card for a code (clamped to the code range)."""
    code = 0 if code < 0 else (DAC_MAX_CODE if code > DAC_MAX_CODE else int(code))
    return code * DAC_LSB_V - DAC_SPAN_V / 2


@dataclass(frozen=True)
class ChannelParams:
    noise_v: float = 0.0  # standard deviation of additive noise at the ADC input
    offset_v: float = 0.0
    drift_v_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("noise_v", "offset_v", "drift_v_s"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"ChannelParams.{name} must be finite, got {v!r}")
        if self.noise_v < 0.0:
            raise ValueError(f"ChannelParams.noise_v must be >= 0, got {self.noise_v!r}")


@dataclass(frozen=True)
class DaqParams:
    scan_rate_hz: float = 1000.0  # per channel; the PCI-1710 does up to 100 kHz in all
    position: ChannelParams = field(default_factory=lambda: ChannelParams(noise_v=1.5e-3))
    pressure: ChannelParams = field(default_factory=lambda: ChannelParams(noise_v=3.0e-3))
    linearity_m: float = 0.05e-3  # KTC-200 linearity (Table 2), as a bow over the stroke

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scan_rate_hz) and 0.0 < self.scan_rate_hz <= 100_000.0):
            raise ValueError(
                f"DaqParams.scan_rate_hz must be in (0, 100000], got {self.scan_rate_hz!r}"
            )


class AdcSample(NamedTuple):
    """One scan of an axis' channels: raw 12-bit counts, and the scan time."""

    pos_counts: int
    p1_counts: int
    p2_counts: int
    ps_counts: int
    t_s: float


class AxisDaq:
    """Sensors + ADC channels of one axis, sampled and held at the scan rate."""

    def __init__(self, params: DaqParams, rng: np.random.Generator, stroke_m: float = 0.2) -> None:
        self.params = params
        self._rng = rng
        self._stroke = stroke_m
        self._period = 1.0 / params.scan_rate_hz
        self._next_t = 0.0
        self.held = AdcSample(0, 0, 0, 0, -1.0)
        self._noise: list[float] = []
        # Position-sensor fault (emulator.plant_faults): (scan time, true position) ->
        # position the sensor reports, applied before the sensor's volts and the ADC.
        self.pos_fault: Callable[[float, float], float] | None = None
        # Supply-transducer fault: (scan time, true supply pressure) -> what it reports.
        self.ps_fault: Callable[[float, float], float] | None = None

    def _channel(self, volts: float, ch: ChannelParams, t_s: float) -> int:
        if not self._noise:  # standard normal draws in blocks: one numpy call per 4096 samples
            self._noise = self._rng.standard_normal(4096).tolist()
        v = volts + ch.offset_v + ch.drift_v_s * t_s + ch.noise_v * self._noise.pop()
        if v != v:  # NaN (channel not modelled) reads 0
            return 0
        c = round(v * _INV_ADC_LSB)
        return 0 if c < 0 else (ADC_MAX_COUNT if c > ADC_MAX_COUNT else c)

    def sensor_volts(self, pos_m: float) -> float:
        bow = self.params.linearity_m * math.sin(math.pi * pos_m / self._stroke)
        return (pos_m + bow) * POS_SENSOR_V_PER_M

    def sample(self, t_s: float, pos_m: float, p1_pa: float, p2_pa: float, ps_pa: float) -> bool:
        """Take a scan if one is due at t_s; returns True when a new sample was taken."""
        if not self.scan_due(t_s):
            return False
        self.convert(t_s, pos_m, p1_pa, p2_pa, ps_pa)
        return True

    def scan_due(self, t_s: float) -> bool:
        """True (and the scan clock advanced) when a scan falls due at t_s."""
        if t_s + 1e-12 < self._next_t:
            return False
        while self._next_t <= t_s + 1e-12:
            self._next_t += self._period
        return True

    def convert(self, t_s: float, pos_m: float, p1_pa: float, p2_pa: float, ps_pa: float) -> None:
        """Quantise one scan's inputs (taken at t_s) into the held sample."""
        if self.pos_fault is not None:
            pos_m = self.pos_fault(t_s, pos_m)
        if self.ps_fault is not None:
            ps_pa = self.ps_fault(t_s, ps_pa)
        pp = self.params.pressure
        k = PRESSURE_SENSOR_V_PER_PA
        ch = self._channel
        self.held = AdcSample(
            ch(self.sensor_volts(pos_m), self.params.position, t_s),
            ch(p1_pa * k, pp, t_s),
            ch(p2_pa * k, pp, t_s),
            ch(ps_pa * k, pp, t_s),
            t_s,
        )
