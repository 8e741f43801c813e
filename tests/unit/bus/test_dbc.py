"""The DBC file is the contract: it loads strictly, fits, and orders ids by priority."""

from __future__ import annotations

import itertools
import subprocess
import sys

import cantools
import pytest
from cantools.database.can import Database

from bus import DBC_PATH
from bus.codec import CRC_SIGNAL, Codec
from bus.messages import ProcessState, SupervisorState, SyncMode

pytestmark = pytest.mark.timeout(30)

# Priority groups, highest first (lower id wins arbitration).
PRIORITY_GROUPS: list[list[str]] = [
    ["TICK"],
    ["DAC_CMD_AX1", "DAC_CMD_AX2"],
    ["ADC_AX1", "ADC_AX2"],
    ["ADC_P_AX1", "ADC_P_AX2"],
    ["PLC_DO", "PLC_DI"],
    ["HB_EMULATOR", "HB_CONTROLLER", "HB_SUPERVISOR"],
    ["CTRL_STATUS", "CTRL_DZ_AX1", "CTRL_DZ_AX2"],
]
CONTROL_PATH = [
    "TICK",
    "DAC_CMD_AX1",
    "DAC_CMD_AX2",
    "ADC_AX1",
    "ADC_AX2",
    "ADC_P_AX1",
    "ADC_P_AX2",
]
#: Frames a supervisor interlock, the PLC I/O or a heartbeat timeout acts on.
SAFETY = ["PLC_DO", "PLC_DI", "HB_EMULATOR", "HB_CONTROLLER", "HB_SUPERVISOR", "CTRL_STATUS"]
#: Telemetry only (plots, OPC tags): no CRC, the 8 bytes are full.
TELEMETRY = ["CTRL_DZ_AX1", "CTRL_DZ_AX2"]


@pytest.fixture(scope="module")
def db() -> Database:
    loaded = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert isinstance(loaded, Database)
    return loaded


def test_every_message_is_in_a_priority_group(db: Database) -> None:
    names = {m.name for m in db.messages}
    grouped = {n for g in PRIORITY_GROUPS for n in g}
    assert names == grouped


def test_ids_ordered_by_priority(db: Database) -> None:
    ids = [[db.get_message_by_name(n).frame_id for n in g] for g in PRIORITY_GROUPS]
    for higher, lower in itertools.pairwise(ids):
        assert max(higher) < min(lower)
    flat = [i for g in ids for i in g]
    assert flat == sorted(flat), "within a group, ids follow the documented order"


def test_classical_standard_frames(db: Database) -> None:
    assert db.dbc is not None
    assert db.dbc.attributes["Baudrate"].value == 1_000_000
    for m in db.messages:
        assert not m.is_extended_frame and m.frame_id < 0x800, m.name
        assert not m.is_fd and 1 <= m.length <= 8, m.name
        assert m.cycle_time, f"{m.name} lacks GenMsgCycleTime"


def test_signals_fit_dlc_without_overlap(db: Database) -> None:
    for m in db.messages:
        used: set[int] = set()
        for s in m.signals:
            assert s.byte_order == "little_endian"
            bits = set(range(s.start, s.start + s.length))
            assert max(bits) < 8 * m.length, f"{m.name}.{s.name} exceeds DLC {m.length}"
            assert not used & bits, f"{m.name}.{s.name} overlaps"
            used |= bits


def test_decision_frames_carry_crc_in_last_byte(db: Database) -> None:
    assert sorted(m.name for m in db.messages) == sorted(CONTROL_PATH + SAFETY + TELEMETRY)
    for m in db.messages:
        names = [s.name for s in m.signals]
        if m.name in CONTROL_PATH + SAFETY:
            crc = m.get_signal_by_name(CRC_SIGNAL)
            assert (crc.start, crc.length) == (8 * (m.length - 1), 8), m.name
        else:
            assert CRC_SIGNAL not in names, m.name


@pytest.mark.parametrize(
    ("message", "signal", "raw", "physical"),
    [
        ("DAC_CMD_AX1", "DAC_CODE", 0, -10.0),
        ("DAC_CMD_AX1", "DAC_CODE", 65535, 10.0 - 20.0 / 65536),
        ("DAC_CMD_AX2", "DAC_CODE", 32768, 0.0),
        ("ADC_AX1", "POS_COUNTS", 4095, 0.2 * 4095 / 4096),
        ("ADC_AX2", "POS_COUNTS", 0, 0.0),
        ("ADC_AX1", "PS_COUNTS", 4095, 10e6 * 4095 / 4096),
        ("ADC_P_AX1", "P1_COUNTS", 2048, 5e6),
        ("ADC_P_AX2", "P2_COUNTS", 4095, 10e6 * 4095 / 4096),
        ("CTRL_STATUS", "SYNC_ERR", -1, -1e-6),
        ("CTRL_DZ_AX1", "M_L_B_L", -5280, -5.28),
    ],
)
def test_scaling_end_points(
    db: Database, message: str, signal: str, raw: int, physical: float
) -> None:
    s = db.get_message_by_name(message).get_signal_by_name(signal)
    assert s.conversion.raw_to_scaled(raw, decode_choices=False) == pytest.approx(physical)


@pytest.mark.parametrize(
    ("message", "enum"),
    [
        ("HB_EMULATOR", ProcessState),
        ("HB_CONTROLLER", ProcessState),
        ("HB_SUPERVISOR", SupervisorState),
    ],
)
def test_state_tables_match_enums(db: Database, message: str, enum: type) -> None:
    choices = db.get_message_by_name(message).get_signal_by_name("STATE").choices
    assert choices is not None
    assert {int(k): str(v) for k, v in choices.items()} == {e.value: e.name for e in enum}


def test_mode_table_matches_enum(db: Database) -> None:
    choices = db.get_message_by_name("CTRL_STATUS").get_signal_by_name("MODE").choices
    assert choices is not None
    assert {int(k): str(v) for k, v in choices.items()} == {e.value: e.name for e in SyncMode}


def test_cantools_dump_accepts_the_file() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
        capture_output=True,
        text=True,
        timeout=20,
        check=True,
    )
    assert "DAC_CMD_AX1" in out.stdout and "Cycle time:     5 ms" in out.stdout


def _crc8_sae_j1850_reference(data: bytes) -> int:
    """CRC-8/SAE-J1850 bit by bit (poly 0x1D, init 0xFF, xorout 0xFF), no twinrig code."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.mark.parametrize("name", SAFETY)
def test_safety_frames_decode_and_check_with_cantools_alone(db: Database, name: str) -> None:
    """A frame the codec encodes, read by a party that shares no code with it:
    cantools decodes the payload from the DBC file, the CRC is recomputed by
    the bitwise reference over id (2 bytes, big-endian) + the bytes before it."""
    m = db.get_message_by_name(name)
    values = {s.name: (s.maximum if s.maximum is not None else 0) for s in m.signals}
    values.pop(CRC_SIGNAL)
    values = {k: int(v) for k, v in values.items()}
    frame = Codec().encode(name, values, scaling=False)
    data = bytes(frame.data)
    assert len(data) == m.length and frame.arbitration_id == m.frame_id
    decoded = m.decode(data, decode_choices=False, scaling=False)
    assert {k: decoded[k] for k in values} == values
    expected = _crc8_sae_j1850_reference(m.frame_id.to_bytes(2, "big") + data[:-1])
    assert decoded[CRC_SIGNAL] == data[-1] == expected
    # and the reference is the catalogue CRC-8/SAE-J1850
    assert _crc8_sae_j1850_reference(b"123456789") == 0x4B
