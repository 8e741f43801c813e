"""Typed records for the message families of ``bus/twinrig.dbc``.

Each record knows its DBC message name and converts through a
:class:`~bus.codec.Codec` only (``to_message`` / ``from_decoded`` /
``from_message``); no record packs bytes itself.

Raw wire quantities stay raw here, as a DAQ card produces them: ADC counts
(``*_counts``) and DAC codes (``dac_code``). Their SI value is the DBC scaling
(``codec.scaling(name, signal).to_physical(raw)`` or ``Decoded.values``);
rounding and clamping SI values to codes is the DAQ model's job. Quantities
that are physical by nature (sync error, dead-zone estimates) are SI floats.

Enum signals map to :class:`enum.IntEnum` classes whose members must equal the
DBC value tables (checked by the unit tests).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, Literal, Protocol

import can

from bus.codec import Codec
from bus.decoded import Decoded, SignalValue

Axis = Literal[1, 2]

#: ``TICK_LO`` of a sample that reflects no command yet (and of the initial sample).
NO_TICK = 0xFFFF
#: ``TICK_LO`` of the controller's 0 V hold before a supervised run.
HOLD_TICK = 0xFFFE


class ProcessState(IntEnum):
    """HB_EMULATOR / HB_CONTROLLER ``STATE``."""

    INIT = 0
    READY = 1
    RUNNING = 2
    STOPPING = 3
    STOPPED = 4
    FAULT = 5


class SupervisorState(IntEnum):
    """HB_SUPERVISOR ``STATE`` (the PLC sequence)."""

    OFF = 0
    PUMP_STARTING = 1
    PRESSURISED = 2
    READY = 3
    RUNNING = 4
    STOPPING = 5
    FAULT = 6
    ESTOP = 7


class SyncMode(IntEnum):
    """CTRL_STATUS ``MODE``: the synchronisation controller in use."""

    NONE = 0
    PID = 1
    LADRC = 2


class Process(IntEnum):
    EMULATOR = 0
    CONTROLLER = 1
    SUPERVISOR = 2


def _axis(value: int) -> Axis:
    if value == 1:
        return 1
    if value == 2:
        return 2
    raise ValueError(f"axis must be 1 or 2, got {value!r}")


def _axis_of(name: str) -> Axis:
    return _axis(int(name[-1]))


class Frame(Protocol):
    """What every record offers."""

    @property
    def message_name(self) -> str: ...

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message: ...


@dataclass(frozen=True)
class Tick:
    """TICK: lockstep tick from the controller."""

    tick: int
    period_us: int

    message_name: ClassVar[str] = "TICK"

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw = {"TICK_CNT": self.tick, "PERIOD_US": self.period_us}
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> Tick:
        return cls(tick=d.raw["TICK_CNT"], period_us=d.raw["PERIOD_US"])


@dataclass(frozen=True)
class DacCommand:
    """DAC_CMD_AX1/2: raw PCI-1723 code (0 = -10 V, 32768 = 0 V, 65535 = +9.99969 V)."""

    axis: Axis
    dac_code: int
    seq: int
    tick_lo: int

    @property
    def message_name(self) -> str:
        return f"DAC_CMD_AX{self.axis}"

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw = {"DAC_CODE": self.dac_code, "SEQ": self.seq, "TICK_LO": self.tick_lo}
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> DacCommand:
        r = d.raw
        return cls(_axis_of(d.name), r["DAC_CODE"], r["SEQ"], r["TICK_LO"])


@dataclass(frozen=True)
class AdcSample:
    """ADC_AX1/2: raw 12-bit displacement and supply-pressure counts."""

    axis: Axis
    pos_counts: int
    ps_counts: int
    sample_cnt: int
    tick_lo: int

    @property
    def message_name(self) -> str:
        return f"ADC_AX{self.axis}"

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw = {
            "POS_COUNTS": self.pos_counts,
            "PS_COUNTS": self.ps_counts,
            "SAMPLE_CNT": self.sample_cnt,
            "TICK_LO": self.tick_lo,
        }
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> AdcSample:
        r = d.raw
        return cls(_axis_of(d.name), r["POS_COUNTS"], r["PS_COUNTS"], r["SAMPLE_CNT"], r["TICK_LO"])


@dataclass(frozen=True)
class AdcPressures:
    """ADC_P_AX1/2: raw 12-bit chamber pressure counts (same sample as ADC_AXn)."""

    axis: Axis
    p1_counts: int
    p2_counts: int
    sample_cnt: int
    tick_lo: int

    @property
    def message_name(self) -> str:
        return f"ADC_P_AX{self.axis}"

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw = {
            "P1_COUNTS": self.p1_counts,
            "P2_COUNTS": self.p2_counts,
            "SAMPLE_CNT": self.sample_cnt,
            "TICK_LO": self.tick_lo,
        }
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> AdcPressures:
        r = d.raw
        return cls(_axis_of(d.name), r["P1_COUNTS"], r["P2_COUNTS"], r["SAMPLE_CNT"], r["TICK_LO"])


@dataclass(frozen=True)
class PlcOutputs:
    """PLC_DO (supervisor -> emulator). ``unload_valve_axN``: True = energised
    = closed, so the pump pressurises the system."""

    motor_contactor_ax1: bool = False
    motor_contactor_ax2: bool = False
    unload_valve_ax1: bool = False
    unload_valve_ax2: bool = False
    amp_enable_ax1: bool = False
    amp_enable_ax2: bool = False
    estop_cmd: bool = False
    scan_cnt: int = 0

    message_name: ClassVar[str] = "PLC_DO"
    _BITS: ClassVar[tuple[str, ...]] = (
        "motor_contactor_ax1",
        "motor_contactor_ax2",
        "unload_valve_ax1",
        "unload_valve_ax2",
        "amp_enable_ax1",
        "amp_enable_ax2",
        "estop_cmd",
    )

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw: dict[str, SignalValue] = {b.upper(): int(getattr(self, b)) for b in self._BITS}
        raw["SCAN_CNT"] = self.scan_cnt
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> PlcOutputs:
        bits = {b: bool(d.raw[b.upper()]) for b in cls._BITS}
        return cls(**bits, scan_cnt=d.raw["SCAN_CNT"])


@dataclass(frozen=True)
class PlcInputs:
    """PLC_DI (emulator -> supervisor): True = contact closed / condition true."""

    pump_running_ax1: bool = False
    pump_running_ax2: bool = False
    pressure_ok_ax1: bool = False
    pressure_ok_ax2: bool = False
    limit_min_ax1: bool = False
    limit_max_ax1: bool = False
    limit_min_ax2: bool = False
    limit_max_ax2: bool = False
    estop_pressed: bool = False
    amp_enabled_ax1: bool = False
    amp_enabled_ax2: bool = False
    scan_cnt: int = 0

    message_name: ClassVar[str] = "PLC_DI"
    _BITS: ClassVar[tuple[str, ...]] = (
        "pump_running_ax1",
        "pump_running_ax2",
        "pressure_ok_ax1",
        "pressure_ok_ax2",
        "limit_min_ax1",
        "limit_max_ax1",
        "limit_min_ax2",
        "limit_max_ax2",
        "estop_pressed",
        "amp_enabled_ax1",
        "amp_enabled_ax2",
    )

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw: dict[str, SignalValue] = {b.upper(): int(getattr(self, b)) for b in self._BITS}
        raw["SCAN_CNT"] = self.scan_cnt
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> PlcInputs:
        bits = {b: bool(d.raw[b.upper()]) for b in cls._BITS}
        return cls(**bits, scan_cnt=d.raw["SCAN_CNT"])


_HB_NAMES: Mapping[Process, str] = {
    Process.EMULATOR: "HB_EMULATOR",
    Process.CONTROLLER: "HB_CONTROLLER",
    Process.SUPERVISOR: "HB_SUPERVISOR",
}


@dataclass(frozen=True)
class Heartbeat:
    """HB_EMULATOR / HB_CONTROLLER / HB_SUPERVISOR."""

    process: Process
    state: ProcessState | SupervisorState
    alive_cnt: int
    fault_code: int = 0

    def __post_init__(self) -> None:
        expected = SupervisorState if self.process is Process.SUPERVISOR else ProcessState
        if not isinstance(self.state, expected):
            raise ValueError(
                f"state of {self.process.name} must be a {expected.__name__}, got {self.state!r}"
            )

    @property
    def message_name(self) -> str:
        return _HB_NAMES[self.process]

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        raw = {"STATE": int(self.state), "ALIVE_CNT": self.alive_cnt, "FAULT_CODE": self.fault_code}
        return codec.encode(self.message_name, raw, scaling=False, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> Heartbeat:
        process = Process[d.name.removeprefix("HB_")]
        state_cls = SupervisorState if process is Process.SUPERVISOR else ProcessState
        return cls(process, state_cls(d.raw["STATE"]), d.raw["ALIVE_CNT"], d.raw["FAULT_CODE"])


@dataclass(frozen=True)
class CtrlStatus:
    """CTRL_STATUS: sync mode, synchronisation error y1 - y2 (m, 1 um resolution)."""

    mode: SyncMode
    sync_err_m: float
    tick_lo: int

    message_name: ClassVar[str] = "CTRL_STATUS"

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        values = {"MODE": int(self.mode), "SYNC_ERR": self.sync_err_m, "TICK_LO": self.tick_lo}
        return codec.encode(self.message_name, values, scaling=True, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> CtrlStatus:
        return cls(SyncMode(d.raw["MODE"]), float(d.values["SYNC_ERR"]), d.raw["TICK_LO"])


@dataclass(frozen=True)
class DeadZoneEstimate:
    """CTRL_DZ_AX1/2: theta = (m_r, m_r*b_r, m_l, m_l*b_l), resolution 0.001."""

    axis: Axis
    m_r: float
    m_r_b_r: float
    m_l: float
    m_l_b_l: float

    @property
    def message_name(self) -> str:
        return f"CTRL_DZ_AX{self.axis}"

    @property
    def theta(self) -> tuple[float, float, float, float]:
        return (self.m_r, self.m_r_b_r, self.m_l, self.m_l_b_l)

    def to_message(self, codec: Codec, *, timestamp: float | None = None) -> can.Message:
        values = {
            "M_R": self.m_r,
            "M_R_B_R": self.m_r_b_r,
            "M_L": self.m_l,
            "M_L_B_L": self.m_l_b_l,
        }
        return codec.encode(self.message_name, values, scaling=True, timestamp=timestamp)

    @classmethod
    def from_decoded(cls, d: Decoded) -> DeadZoneEstimate:
        v = d.values
        return cls(
            _axis_of(d.name),
            float(v["M_R"]),
            float(v["M_R_B_R"]),
            float(v["M_L"]),
            float(v["M_L_B_L"]),
        )


TypedFrame = (
    Tick
    | DacCommand
    | AdcSample
    | AdcPressures
    | PlcOutputs
    | PlcInputs
    | Heartbeat
    | CtrlStatus
    | DeadZoneEstimate
)

_FROM_DECODED: Mapping[str, Callable[[Decoded], TypedFrame]] = {
    "TICK": Tick.from_decoded,
    "DAC_CMD_AX1": DacCommand.from_decoded,
    "DAC_CMD_AX2": DacCommand.from_decoded,
    "ADC_AX1": AdcSample.from_decoded,
    "ADC_AX2": AdcSample.from_decoded,
    "ADC_P_AX1": AdcPressures.from_decoded,
    "ADC_P_AX2": AdcPressures.from_decoded,
    "PLC_DO": PlcOutputs.from_decoded,
    "PLC_DI": PlcInputs.from_decoded,
    "HB_EMULATOR": Heartbeat.from_decoded,
    "HB_CONTROLLER": Heartbeat.from_decoded,
    "HB_SUPERVISOR": Heartbeat.from_decoded,
    "CTRL_STATUS": CtrlStatus.from_decoded,
    "CTRL_DZ_AX1": DeadZoneEstimate.from_decoded,
    "CTRL_DZ_AX2": DeadZoneEstimate.from_decoded,
}


def from_decoded(d: Decoded) -> TypedFrame:
    """The typed record for a decoded frame."""
    try:
        convert = _FROM_DECODED[d.name]
    except KeyError:
        raise KeyError(f"no typed record for message {d.name!r}") from None
    return convert(d)


def from_message(codec: Codec, msg: can.Message) -> TypedFrame:
    """Decode ``msg`` with ``codec`` into its typed record (codec errors propagate)."""
    return from_decoded(codec.decode(msg))
