"""Codec: byte vectors, strict encode, typed rejection and counting of bad frames."""

from __future__ import annotations

import dataclasses

import can
import pytest

from bus.codec import Codec
from bus.crc import crc8_sae_j1850
from bus.decoded import CodecStats, DecodeError, DecodeFailure, EncodeError, UnknownFrame
from bus.messages import (
    AdcPressures,
    AdcSample,
    CtrlStatus,
    DacCommand,
    DeadZoneEstimate,
    Heartbeat,
    PlcInputs,
    PlcOutputs,
    Process,
    ProcessState,
    SupervisorState,
    SyncMode,
    Tick,
    from_message,
)

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def codec() -> Codec:
    return Codec()


def frame(arb_id: int, hexdata: str, **kw: object) -> can.Message:
    data = bytes.fromhex(hexdata)
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=data, **kw)  # type: ignore[arg-type]


def _crc_bitwise(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc8_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value


@pytest.mark.parametrize(
    "payload", [b"", b"\x00", b"\x00\x20\xff\xff\x07\x34\x12", bytes(range(9))]
)
def test_crc8_matches_bitwise_reference(payload: bytes) -> None:
    assert crc8_sae_j1850(payload) == _crc_bitwise(payload)


# Hand-derived little-endian layouts; CRC bytes from the bitwise reference above.
VECTORS: list[tuple[int, str, str, dict[str, int], dict[str, float]]] = [
    (0x010, "0100000088136F", "TICK", {"TICK_CNT": 1, "PERIOD_US": 5000}, {}),
    (
        0x020,
        "FFFF073412FA",
        "DAC_CMD_AX1",
        {"DAC_CODE": 65535, "SEQ": 7, "TICK_LO": 0x1234},
        {"DAC_CODE": 10.0 - 20.0 / 65536},
    ),
    (
        0x021,
        "000000000064",
        "DAC_CMD_AX2",
        {"DAC_CODE": 0, "SEQ": 0, "TICK_LO": 0},
        {"DAC_CODE": -10.0},
    ),
    (
        0x030,
        "FF0F8003EFBECC",
        "ADC_AX1",
        {"POS_COUNTS": 4095, "PS_COUNTS": 2048, "SAMPLE_CNT": 3, "TICK_LO": 0xBEEF},
        {"POS_COUNTS": 0.2 * 4095 / 4096, "PS_COUNTS": 5e6},
    ),
    (
        0x041,
        "0000000000006A",
        "ADC_P_AX2",
        {"P1_COUNTS": 0, "P2_COUNTS": 0, "SAMPLE_CNT": 0, "TICK_LO": 0},
        {"P1_COUNTS": 0.0},
    ),
    (
        0x101,
        "010109D1",
        "PLC_DI",
        {"PUMP_RUNNING_AX1": 1, "ESTOP_PRESSED": 1, "LIMIT_MAX_AX2": 0, "SCAN_CNT": 9},
        {},
    ),
    (
        0x100,
        "3F05CF",
        "PLC_DO",
        {
            "MOTOR_CONTACTOR_AX1": 1,
            "MOTOR_CONTACTOR_AX2": 1,
            "UNLOAD_VALVE_AX1": 1,
            "UNLOAD_VALVE_AX2": 1,
            "AMP_ENABLE_AX1": 1,
            "AMP_ENABLE_AX2": 1,
            "ESTOP_CMD": 0,
            "SCAN_CNT": 5,
        },
        {},
    ),
    (0x300, "0203000097", "HB_EMULATOR", {"STATE": 2, "ALIVE_CNT": 3, "FAULT_CODE": 0}, {}),
    (
        0x302,
        "07FF020197",
        "HB_SUPERVISOR",
        {"STATE": 7, "ALIVE_CNT": 255, "FAULT_CODE": 0x0102},
        {},
    ),
    (
        0x400,
        "0285FFFF01001C",
        "CTRL_STATUS",
        {"MODE": 2, "SYNC_ERR": -123, "TICK_LO": 1},
        {"SYNC_ERR": -123e-6},
    ),
    (
        0x401,
        "B004780F400660EB",
        "CTRL_DZ_AX1",
        {"M_R": 1200, "M_R_B_R": 3960, "M_L": 1600, "M_L_B_L": -5280},
        {"M_R": 1.2, "M_R_B_R": 3.96, "M_L": 1.6, "M_L_B_L": -5.28},
    ),
]


@pytest.mark.parametrize(("arb_id", "hexdata", "name", "raw", "phys"), VECTORS)
def test_decode_vectors(
    codec: Codec, arb_id: int, hexdata: str, name: str, raw: dict[str, int], phys: dict[str, float]
) -> None:
    d = codec.decode(frame(arb_id, hexdata, timestamp=12.5))
    assert d.name == name and d.frame_id == arb_id and d.timestamp == 12.5
    for sig, value in raw.items():
        assert d.raw[sig] == value and isinstance(d.raw[sig], int)
    for sig, value in phys.items():
        assert d.values[sig] == pytest.approx(value, abs=1e-12, rel=1e-12)
    assert "CRC8" not in d.raw and "CRC8" not in d.values


@pytest.mark.parametrize(("arb_id", "hexdata", "name", "raw", "phys"), VECTORS)
def test_encode_vectors(
    codec: Codec, arb_id: int, hexdata: str, name: str, raw: dict[str, int], phys: dict[str, float]
) -> None:
    full = dict.fromkeys(codec.signal_names(name), 0) | raw
    msg = codec.encode(name, full, scaling=False)
    assert msg.arbitration_id == arb_id and not msg.is_extended_id and not msg.is_rx
    assert msg.data.hex().upper() == hexdata


def test_integer_signals_are_ints_scaled_signals_floats(codec: Codec) -> None:
    d = codec.decode(frame(0x030, "FF0F8003EFBECC"))
    assert isinstance(d.values["SAMPLE_CNT"], int)
    assert isinstance(d.values["POS_COUNTS"], float)


def test_encode_physical_rounds_to_nearest_code(codec: Codec) -> None:
    sc = codec.scaling("DAC_CMD_AX1", "DAC_CODE")
    assert (sc.factor, sc.offset, sc.unit) == (pytest.approx(20 / 65536), -10.0, "V")
    msg = codec.encode("DAC_CMD_AX1", {"DAC_CODE": 5.0, "SEQ": 0, "TICK_LO": 0})
    code = codec.decode(msg).raw["DAC_CODE"]
    assert code == round(sc.to_raw(5.0))
    assert abs(sc.to_physical(code) - 5.0) <= sc.factor / 2


def test_enum_by_name(codec: Codec) -> None:
    msg = codec.encode("HB_SUPERVISOR", {"STATE": "ESTOP", "ALIVE_CNT": 1, "FAULT_CODE": 0})
    assert codec.decode(msg).raw["STATE"] == 7
    assert codec.choices("HB_SUPERVISOR", "STATE")[7] == "ESTOP"


@pytest.mark.parametrize(
    ("name", "values", "signal", "kw"),
    [
        ("DAC_CMD_AX1", {"DAC_CODE": 10.5, "SEQ": 0, "TICK_LO": 0}, "DAC_CODE", {}),
        (
            "DAC_CMD_AX1",
            {"DAC_CODE": 65536, "SEQ": 0, "TICK_LO": 0},
            "DAC_CODE",
            {"scaling": False},
        ),
        ("DAC_CMD_AX1", {"DAC_CODE": -1, "SEQ": 0, "TICK_LO": 0}, "DAC_CODE", {"scaling": False}),
        ("DAC_CMD_AX1", {"DAC_CODE": 1.5, "SEQ": 0, "TICK_LO": 0}, "DAC_CODE", {"scaling": False}),
        ("DAC_CMD_AX1", {"DAC_CODE": 0.0, "TICK_LO": 0}, "SEQ", {}),
        ("DAC_CMD_AX1", {"DAC_CODE": 0.0, "SEQ": 0, "TICK_LO": 0, "SPEED": 1}, "SPEED", {}),
        ("DAC_CMD_AX1", {"DAC_CODE": 0.0, "SEQ": 0, "TICK_LO": 0, "CRC8": 1}, "CRC8", {}),
        ("DAC_CMD_AX1", {"DAC_CODE": float("nan"), "SEQ": 0, "TICK_LO": 0}, "DAC_CODE", {}),
        (
            "ADC_AX1",
            {"POS_COUNTS": 0.21, "PS_COUNTS": 0, "SAMPLE_CNT": 0, "TICK_LO": 0},
            "POS_COUNTS",
            {},
        ),
        (
            "ADC_AX1",
            {"POS_COUNTS": 4096, "PS_COUNTS": 0, "SAMPLE_CNT": 0, "TICK_LO": 0},
            "POS_COUNTS",
            {"scaling": False},
        ),
        ("HB_EMULATOR", {"STATE": 6, "ALIVE_CNT": 0, "FAULT_CODE": 0}, "STATE", {}),
        ("HB_EMULATOR", {"STATE": "ESTOP", "ALIVE_CNT": 0, "FAULT_CODE": 0}, "STATE", {}),
        ("CTRL_DZ_AX1", {"M_R": 40.0, "M_R_B_R": 0, "M_L": 0, "M_L_B_L": 0}, "M_R", {}),
        ("PLC_DI", {"PUMP_RUNNING_AX1": 1}, "PUMP_RUNNING_AX2", {}),
        (
            "PLC_DO",
            {
                "MOTOR_CONTACTOR_AX1": 2,
                "MOTOR_CONTACTOR_AX2": 0,
                "UNLOAD_VALVE_AX1": 0,
                "UNLOAD_VALVE_AX2": 0,
                "AMP_ENABLE_AX1": 0,
                "AMP_ENABLE_AX2": 0,
                "ESTOP_CMD": 0,
                "SCAN_CNT": 0,
            },
            "MOTOR_CONTACTOR_AX1",
            {},
        ),
        ("TICK", {"TICK_CNT": "x", "PERIOD_US": 0}, "TICK_CNT", {}),
    ],
)
def test_strict_encode_names_the_signal(
    codec: Codec, name: str, values: dict[str, object], signal: str, kw: dict[str, bool]
) -> None:
    with pytest.raises(EncodeError) as info:
        codec.encode(name, values, **kw)  # type: ignore[arg-type]
    assert info.value.signal == signal and info.value.message_name == name
    assert signal in str(info.value)


def test_encode_unknown_message(codec: Codec) -> None:
    with pytest.raises(EncodeError, match="no such message") as info:
        codec.encode("DAC_CMD_AX3", {})
    assert info.value.signal is None


def test_unknown_id_counted_and_typed(codec: Codec) -> None:
    with pytest.raises(UnknownFrame) as info:
        codec.decode(frame(0x7FF, "00"))
    assert info.value.arbitration_id == 0x7FF
    ext = can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=b"\x00")
    assert codec.try_decode(ext) is None
    assert codec.stats == CodecStats(unknown=2)


@pytest.mark.parametrize(
    ("msg", "failure", "chained"),
    [
        (frame(0x020, "FFFF073412"), DecodeFailure.WRONG_DLC, True),
        (frame(0x020, "FFFF073412FA00"), DecodeFailure.WRONG_DLC, True),
        (frame(0x020, "FFFF073412FB"), DecodeFailure.BAD_CHECKSUM, False),
        # axis-1 payload under the axis-2 id: the id is part of the CRC
        (frame(0x021, "FFFF073412FA"), DecodeFailure.BAD_CHECKSUM, False),
        (
            can.Message(
                arbitration_id=0x020, is_extended_id=True, data=bytes.fromhex("FFFF073412FA")
            ),
            DecodeFailure.EXTENDED_ID,
            False,
        ),
        (
            can.Message(arbitration_id=0x020, is_extended_id=False, is_remote_frame=True, dlc=6),
            DecodeFailure.REMOTE_FRAME,
            False,
        ),
        (
            can.Message(arbitration_id=0x020, is_extended_id=False, is_error_frame=True),
            DecodeFailure.ERROR_FRAME,
            False,
        ),
        (
            can.Message(
                arbitration_id=0x020,
                is_extended_id=False,
                is_fd=True,
                data=bytes.fromhex("FFFF073412FA"),
            ),
            DecodeFailure.FD_FRAME,
            False,
        ),
        (frame(0x300, "0600000055"), DecodeFailure.OUT_OF_RANGE, False),  # STATE 6 not in table
        (frame(0x400, "03000000000042"), DecodeFailure.OUT_OF_RANGE, False),
        # the frames that carry CRC8 since the safety change: one flipped bit is rejected
        (frame(0x100, "3E05CF"), DecodeFailure.BAD_CHECKSUM, False),  # MOTOR_CONTACTOR_AX1 off
        (frame(0x101, "010109D0"), DecodeFailure.BAD_CHECKSUM, False),
        (frame(0x300, "0503000097"), DecodeFailure.BAD_CHECKSUM, False),  # RUNNING -> FAULT
        (frame(0x302, "07FF0201"), DecodeFailure.WRONG_DLC, True),  # the old 4-byte layout
        (frame(0x400, "0285FFFF01011C"), DecodeFailure.BAD_CHECKSUM, False),
    ],
)
def test_malformed_frames_counted_and_typed(
    codec: Codec, msg: can.Message, failure: DecodeFailure, chained: bool
) -> None:
    with pytest.raises(DecodeError) as info:
        codec.decode(msg)
    err = info.value
    assert err.failure is failure and err.arbitration_id == msg.arbitration_id
    if chained:
        import cantools.database

        assert isinstance(err.__cause__, cantools.database.DecodeError)
    assert codec.stats.malformed == 1 and codec.stats.decoded == 0


def test_dlc_field_disagreeing_with_data_is_wrong_dlc(codec: Codec) -> None:
    msg = frame(0x020, "FFFF073412FA")
    msg.dlc = 8
    with pytest.raises(DecodeError) as info:
        codec.decode(msg)
    assert info.value.failure is DecodeFailure.WRONG_DLC


def test_try_decode_counts(codec: Codec) -> None:
    assert codec.try_decode(frame(0x020, "FFFF073412FA")) is not None
    assert codec.try_decode(frame(0x020, "FFFF073412FB")) is None
    assert codec.try_decode(frame(0x555, "")) is None
    s = codec.stats
    assert (s.decoded, s.bad_checksum, s.unknown, s.malformed) == (1, 1, 1, 1)


TYPED = [
    Tick(tick=123456, period_us=5000),
    DacCommand(axis=1, dac_code=40000, seq=9, tick_lo=456),
    DacCommand(axis=2, dac_code=0, seq=255, tick_lo=65535),
    AdcSample(axis=1, pos_counts=2047, ps_counts=4000, sample_cnt=1, tick_lo=2),
    AdcSample(axis=2, pos_counts=0, ps_counts=4095, sample_cnt=255, tick_lo=0),
    AdcPressures(axis=1, p1_counts=100, p2_counts=200, sample_cnt=3, tick_lo=4),
    AdcPressures(axis=2, p1_counts=4095, p2_counts=0, sample_cnt=3, tick_lo=4),
    PlcOutputs(motor_contactor_ax1=True, unload_valve_ax2=True, estop_cmd=True, scan_cnt=7),
    PlcInputs(pump_running_ax2=True, limit_max_ax1=True, amp_enabled_ax2=True, scan_cnt=200),
    Heartbeat(Process.EMULATOR, ProcessState.RUNNING, 12, 0),
    Heartbeat(Process.CONTROLLER, ProcessState.FAULT, 0, 65535),
    Heartbeat(Process.SUPERVISOR, SupervisorState.PRESSURISED, 255, 3),
    CtrlStatus(SyncMode.LADRC, -0.001234, 77),
    DeadZoneEstimate(axis=2, m_r=1.2, m_r_b_r=3.96, m_l=1.7, m_l_b_l=-5.61),
]


@pytest.mark.parametrize("record", TYPED, ids=lambda r: type(r).__name__)
def test_typed_round_trip(codec: Codec, record: object) -> None:
    msg = record.to_message(codec)  # type: ignore[attr-defined]
    assert codec.name_of(msg.arbitration_id) == record.message_name  # type: ignore[attr-defined]
    back = from_message(codec, msg)
    assert type(back) is type(record)
    for f in dataclasses.fields(back):  # type: ignore[arg-type]
        got, want = getattr(back, f.name), getattr(record, f.name)
        if isinstance(want, float):
            assert got == pytest.approx(want, abs=1e-9)  # within DBC resolution
        else:
            assert got == want and type(got) is type(want)


def test_heartbeat_state_type_checked() -> None:
    with pytest.raises(ValueError, match="SupervisorState"):
        Heartbeat(Process.SUPERVISOR, ProcessState.RUNNING, 0)


def test_typed_records_keep_raw_codes(codec: Codec) -> None:
    msg = AdcSample(axis=1, pos_counts=4095, ps_counts=0, sample_cnt=0, tick_lo=0).to_message(codec)
    decoded = codec.decode(msg)
    assert decoded.raw["POS_COUNTS"] == 4095
    assert decoded.values["POS_COUNTS"] == pytest.approx(0.2 * 4095 / 4096)


@pytest.mark.parametrize("fast", [True, False])
def test_crc_check_off_decodes_a_flipped_bit_and_still_encodes_the_crc(fast: bool) -> None:
    """The mutants' switch: a PLC_DO with MOTOR_CONTACTOR_AX1 flipped off passes
    (and is acted on: the value is the flipped one); encode is unchanged."""
    on, off = Codec(fast=fast), Codec(fast=fast, check_crc=False)
    assert on.check_crc and not off.check_crc
    bad = frame(0x100, "3E05CF")
    with pytest.raises(DecodeError):
        on.decode(bad)
    d = off.decode(bad)
    assert d.raw["MOTOR_CONTACTOR_AX1"] == 0 and d.raw["MOTOR_CONTACTOR_AX2"] == 1
    assert off.stats.bad_checksum == 0 and off.stats.decoded == 1
    values = {"POS_COUNTS": 4095, "PS_COUNTS": 2048, "SAMPLE_CNT": 3, "TICK_LO": 0xBEEF}
    assert (off.encode("ADC_AX1", values, scaling=False).data
            == on.encode("ADC_AX1", values, scaling=False).data)
    # the range checks stay on: only the CRC is skipped
    with pytest.raises(DecodeError) as info:
        off.decode(frame(0x300, "0600000000"))
    assert info.value.failure is DecodeFailure.OUT_OF_RANGE
