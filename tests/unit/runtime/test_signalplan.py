"""A vendor's DBC through the signal map: units to SI, the command extras, the
roles a vendor DBC leaves off, every mistake at load in one line each.

The DBCs are the fake vendor rig's (tests/integration/vendor_dbc/, written by
tests/integration/vendor_rig.py with cantools only), plus a few written here;
frames are checked with cantools, not with twinrig's codec.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.codec import Codec
from bus.crc import CHECKSUMS, crc8_sae_j1850
from bus.decoded import UnknownFrame
from controller.process.bus_side import ControllerIO
from runtime.config import Config, ConfigError, load_config

VENDOR = Path(__file__).resolve().parents[2] / "integration" / "vendor_dbc"
ROLES = {"position_ax1": "POS_AX1.POSITION", "position_ax2": "POS_AX2.POSITION",
         "command_ax1": "VALVE_CMD_AX1.SETPOINT", "command_ax2": "VALVE_CMD_AX2.SETPOINT",
         "command_seq": "ALIVE"}


def _toml(value: Any) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + " }"
    return json.dumps(value)


def config(tmp_path: Path, dbc: str | Path, **signals: Any) -> Config:
    """A realtime deployment on ``dbc`` (a vendor_dbc variant name or a path) with
    the four roles and the alive counter, ``signals`` added (``None``: left out)."""
    path = VENDOR / f"vendor_{dbc}.dbc" if isinstance(dbc, str) else dbc
    table = {k: v for k, v in {**ROLES, **signals}.items() if v is not None}
    lines = ["[bus]", f"dbc = {json.dumps(str(path))}", "[controller]", 'clock = "realtime"',
             "[signals]", *(f"{k} = {_toml(v)}" for k, v in table.items())]
    toml = tmp_path / "rig.toml"
    toml.write_text("\n".join(lines) + "\n")
    return load_config(toml)


def errors(tmp_path: Path, dbc: str | Path, **signals: Any) -> list[str]:
    with pytest.raises(ConfigError) as exc:
        config(tmp_path, dbc, **signals)
    return str(exc.value).splitlines()


def io_of(cfg: Config) -> ControllerIO:
    return ControllerIO(cfg, cfg.codec())


def decoded(cfg: Config, msg: can.Message) -> dict[str, Any]:
    db = cantools.database.load_file(cfg.bus.dbc)
    return dict(db.decode_message(msg.arbitration_id, msg.data, decode_choices=False))


def frame(arb_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=data)


# --------------------------------------------------------------------------- units


def test_positions_in_mm_read_as_metres(tmp_path: Path) -> None:
    cfg = config(tmp_path, "mm")
    io = io_of(cfg)
    db = cantools.database.load_file(cfg.bus.dbc)
    data = db.encode_message("POS_AX1", {"POSITION": 123.45, "SAMPLE_CNT": 3})
    io.receive(frame(0x181, data))
    r = io.position(1)
    assert r is not None and r.value == pytest.approx(0.12345, abs=1e-9)


@pytest.mark.parametrize(("full_scale", "volts", "percent"), [
    (None, 7.0, 70.0), (None, -10.0, -100.0), (None, 0.0, 0.0), (24.0, 6.0, 25.0),
])
def test_a_command_in_percent_of_the_full_scale(tmp_path: Path, full_scale: float | None,
                                                volts: float, percent: float) -> None:
    cfg = config(tmp_path, "percent", command_full_scale_v=full_scale)
    io = io_of(cfg)
    m1, _ = io.command_messages(volts, volts, 0)
    assert decoded(cfg, m1)["SETPOINT"] == pytest.approx(percent)
    assert io.command_volts(volts) == pytest.approx(volts)


def test_a_role_may_state_its_own_scale_instead_of_the_unit(tmp_path: Path) -> None:
    dbc = tmp_path / "nounit.dbc"
    dbc.write_text((VENDOR / "vendor_mm.dbc").read_text().replace('"mm"', '""'))
    lines = errors(tmp_path, dbc)  # one line per role
    assert len(lines) == 2 and all("no unit" in line for line in lines), lines
    assert "POS_AX1.POSITION" in lines[0] and "POS_AX2.POSITION" in lines[1], lines
    cfg = config(tmp_path, dbc, position_ax1={"signal": "POS_AX1.POSITION", "scale": 1e-3},
                 position_ax2={"signal": "POS_AX2.POSITION", "scale": 1e-3, "offset": 0.01})
    io = io_of(cfg)
    db = cantools.database.load_file(dbc)
    io.receive(frame(0x182, db.encode_message("POS_AX2", {"POSITION": 100.0, "SAMPLE_CNT": 0})))
    r = io.position(2)
    assert r is not None and r.value == pytest.approx(0.11)


@settings(max_examples=40, deadline=None)
@given(factor=st.sampled_from([1e-6, 5e-6, 0.001, 0.005, 0.01, 0.1]),
       offset=st.sampled_from([0.0, -10.0, 2.5]),
       unit=st.sampled_from([("m", 1.0), ("mm", 1e-3), ("um", 1e-6)]),
       raw=st.integers(0, 0xFFFF))
def test_positions_round_trip_through_cantools_in_any_unit(
        tmp_path_factory: pytest.TempPathFactory, factor: float, offset: float,
        unit: tuple[str, float], raw: int) -> None:
    name, to_m = unit
    lo, hi = offset, offset + 0xFFFF * factor
    # the range as written must hold the top raw value: repr, not :g (six digits
    # rounded -9.672325 down to -9.67232, outside the codec's window)
    pos = f'SG_ POSITION : 0|16@1+ ({factor:g},{offset:g}) [{lo!r}|{hi!r}] "{name}" CONTROLLER'
    text = (VENDOR / "vendor_base.dbc").read_text().replace(
        'SG_ POSITION : 0|16@1+ (5e-06,0) [0|0.25] "m" CONTROLLER', pos)
    tmp = tmp_path_factory.mktemp("dbc")
    dbc = tmp / "v.dbc"
    dbc.write_text(text)
    cfg = config(tmp, dbc)
    io = io_of(cfg)
    db = cantools.database.load_file(dbc)
    physical = raw * factor + offset
    data = db.encode_message("POS_AX1", {"POSITION": physical, "SAMPLE_CNT": 0}, strict=False)
    io.receive(frame(0x181, data))
    got = db.decode_message(0x181, data)["POSITION"]
    r = io.position(1)
    assert r is not None and r.value == pytest.approx(float(got) * to_m, rel=1e-12, abs=1e-15)


# --------------------------------------------------------------------------- command extras


def test_the_enable_bit_follows_the_controllers_state(tmp_path: Path) -> None:
    cfg = config(tmp_path, "enable", extras={"ENABLE": "enable"})
    io = io_of(cfg)
    enable = [decoded(cfg, io.command_messages(0.0, 0.0, 0)[0])["ENABLE"]]
    for state in ("READY", "RUNNING", "FAULT", "RUNNING", "STOPPING"):
        io.heartbeat(state, 0)
        enable.append(decoded(cfg, io.command_messages(1.0, 1.0, 0)[1])["ENABLE"])
    assert enable == [0, 0, 1, 0, 1, 0]


def test_a_constant_by_value_table_name_or_by_number(tmp_path: Path) -> None:
    for value in ("SETPOINT", 2):
        cfg = config(tmp_path, "opmode", extras={"OPMODE": value})
        assert decoded(cfg, io_of(cfg).command_messages(0.0, 0.0, 0)[0])["OPMODE"] == 2


@pytest.mark.parametrize("lo_hi", [(0, 14), (0, 15), (1, 4), (3, 200), (0, 255), (7, 7)])
def test_the_alive_counter_wraps_within_the_dbc_range(tmp_path: Path,
                                                      lo_hi: tuple[int, int]) -> None:
    lo, hi = lo_hi
    text = (VENDOR / "vendor_base.dbc").read_text().replace(
        'SG_ ALIVE : 16|8@1+ (1,0) [0|255]', f'SG_ ALIVE : 16|8@1+ (1,0) [{lo}|{hi}]')
    dbc = tmp_path / "alive.dbc"
    dbc.write_text(text)
    cfg = config(tmp_path, dbc)
    io = io_of(cfg)
    seen = [decoded(cfg, io.command_messages(0.0, 0.0, 0)[0])["ALIVE"] for _ in range(600)]
    span = hi - lo + 1
    assert all(lo <= a <= hi for a in seen)
    assert all((b - a) % span == 1 % span for a, b in itertools.pairwise(seen))


@settings(max_examples=25, deadline=None)
@given(bits=st.integers(2, 8), data=st.data())
def test_any_counter_range_wraps_in_range(tmp_path_factory: pytest.TempPathFactory, bits: int,
                                          data: st.DataObject) -> None:
    lo = data.draw(st.integers(0, (1 << bits) - 1))
    hi = data.draw(st.integers(max(lo, 1), (1 << bits) - 1))  # [0|0]: "no range" in a DBC
    text = (VENDOR / "vendor_counter4.dbc").read_text().replace(
        "SG_ ALIVE : 16|4@1+ (1,0) [0|14]", f"SG_ ALIVE : 16|{bits}@1+ (1,0) [{lo}|{hi}]")
    tmp = tmp_path_factory.mktemp("dbc")
    dbc = tmp / "c.dbc"
    dbc.write_text(text)
    cfg = config(tmp, dbc)
    io = io_of(cfg)
    span = hi - lo + 1
    seen = [decoded(cfg, io.command_messages(0.0, 0.0, 0)[1])["ALIVE"]
            for _ in range(2 * span + 3)]
    assert all(lo <= a <= hi for a in seen)
    assert all((b - a) % span == 1 % span for a, b in itertools.pairwise(seen))


@pytest.mark.parametrize("kind", sorted(CHECKSUMS))
def test_a_declared_checksum_covers_the_rest_of_the_payload(tmp_path: Path, kind: str) -> None:
    text = (VENDOR / "vendor_base.dbc").read_text().replace(
        "BO_ 513 VALVE_CMD_AX1: 4 CONTROLLER", "BO_ 513 VALVE_CMD_AX1: 4 CONTROLLER\n"
        ' SG_ CHK : 24|8@1+ (1,0) [0|255] "" RIG_IO').replace(
        "BO_ 514 VALVE_CMD_AX2: 4 CONTROLLER", "BO_ 514 VALVE_CMD_AX2: 4 CONTROLLER\n"
        ' SG_ CHK : 24|8@1+ (1,0) [0|255] "" RIG_IO')
    dbc = tmp_path / "chk.dbc"
    dbc.write_text(text)
    cfg = config(tmp_path, dbc, extras={"CHK": f"checksum:{kind}"})
    io = io_of(cfg)
    for volts in (-3.0, 0.0, 4.2):
        for msg in io.command_messages(volts, volts, 0):
            body = bytes(msg.data[:3])
            expected = {"crc8_j1850": crc8_sae_j1850(body),
                        "crc8_j1850_id": crc8_sae_j1850(msg.arbitration_id.to_bytes(2, "big")
                                                        + body),
                        "xor8": body[0] ^ body[1] ^ body[2],
                        "sum8": sum(body) & 0xFF}[kind]
            assert msg.data[3] == expected


# --------------------------------------------------------------------------- refusals at load


@pytest.mark.parametrize(("variant", "signals", "needles"), [
    ("enable", {}, ("VALVE_CMD_AX1.ENABLE", "VALVE_CMD_AX2.ENABLE", "no declared value")),
    ("opmode", {}, ("OPMODE", "no declared value")),
    ("opmode", {"extras": {"OPMODE": 0}}, ("OPMODE", "constant 0", "[1|4]")),
    ("opmode", {"extras": {"OPMODE": "RUN"}}, ("OPMODE", "'RUN'", "SETPOINT")),
    ("opmode", {"extras": {"OPMODE": "enable"}}, ("OPMODE", '"enable" needs 0 and 1')),
    ("opmode", {"extras": {"OPMODE": "checksum:crc8_j1850"}}, ("OPMODE", "one whole unsigned")),
    ("opmode", {"extras": {"OPMODE": "checksum:md5"}}, ("unknown checksum 'md5'",)),
    ("base", {"extras": {"ENABLE": "enable"}}, ("ENABLE", "no mapped command message")),
    ("base", {"extras": {"HPU_STATUS.SUPPLY_P": 1}}, ("HPU_STATUS", "not a mapped command")),
    ("base", {"extras": {"SAMPLE_CNT": "enable"}}, ("SAMPLE_CNT", "is for a command message")),
    ("percent", {"command_full_scale_v": 0.0}, ("command_full_scale_v must be > 0",)),
    ("base", {"controller_heartbeat": "VENDOR_HB"}, ("controller_heartbeat", "VENDOR_HB")),
    ("base", {"p1_ax1": "HPU_STATUS.PUMP_RUNNING"}, ("HPU_STATUS.PUMP_RUNNING", "no unit")),
    ("base", {"p1_ax1": "HPU_STATUS.SUPPLY_P", "position_ax2": "HPU_STATUS.SUPPLY_P"},
     ("position_ax2", "HPU_STATUS.SUPPLY_P", "'bar' is not a length")),
    ("extras", {"position_ax2": "VENDOR_OIL.OIL_TEMP"}, ("VENDOR_OIL", "float")),
    ("extras", {"position_ax2": "VENDOR_MUX.PAGE"}, ("VENDOR_MUX", "multiplexed")),
    ("extras", {"position_ax2": "VENDOR_EXT_DIAG.BOOTS"}, ("VENDOR_EXT_DIAG", "extended id")),
    ("base", {"position_ax1": None}, ("position_ax1 is required",)),
    ("base", {"tick": "POS_AX1.SAMPLE_CNT", "position_ax1": {"signal": "POS_AX1.POSITION",
                                                               "gain": 2}},
     ("position_ax1", "not gain")),
])
def test_mistakes_are_one_line_naming_the_signal(tmp_path: Path, variant: str,
                                                 signals: dict[str, Any],
                                                 needles: tuple[str, ...]) -> None:
    lines = errors(tmp_path, variant, **signals)
    assert len(lines) == 1, lines
    assert all(n in lines[0] for n in needles), lines[0]


def test_every_mistake_at_once(tmp_path: Path) -> None:
    lines = errors(tmp_path, "opmode", position_ax2="POS_AX2.POS", command_full_scale_v=-1.0,
                   controller_heartbeat="VENDOR_HB", extras={"OPMODE": 9, "NOPE": 1})
    assert len(lines) == 5, lines
    for needle in ("POS_AX2 has no signal 'POS'", "command_full_scale_v",
                   "VENDOR_HB", "constant 9", "NOPE"):
        assert any(needle in line for line in lines), needle


def test_a_vendor_dbc_leaves_the_twinrig_only_roles_off(tmp_path: Path) -> None:
    sm = config(tmp_path, "base").signals
    for role in ("tick", "tick_period_us", "position_tick_ax1", "p1_ax1", "pressure_tick_ax2",
                 "emulator_heartbeat", "supervisor_heartbeat", "controller_heartbeat",
                 "status", "deadzone_ax1", "command_tick"):
        assert getattr(sm, role) == "", role
    assert sm.command_seq == "ALIVE"


def test_twinrigs_own_dbc_keeps_its_roles(tmp_path: Path) -> None:
    default = load_config(None).signals
    assert default.tick == "TICK.TICK_CNT" and default.status == "CTRL_STATUS"
    io = io_of(load_config(None))
    assert io.plan.scalings and all(lin.identity for lin in io.plan.scalings.values())


def test_unmapped_unsupported_messages_load_and_are_unknown_frames() -> None:
    codec = Codec(VENDOR / "vendor_extras.dbc")
    assert "POS_AX1" in codec.message_names
    for name, why in (("VENDOR_EXT_DIAG", "extended id"), ("VENDOR_MUX", "multiplexed"),
                      ("VENDOR_OIL", "float")):
        assert name not in codec.message_names
        reason = codec.unsupported(name)
        assert reason is not None and why in reason and name in reason
    assert codec.unsupported("POS_AX1") is None
    with pytest.raises(UnknownFrame):
        codec.decode(frame(0x301, bytes(4)))


# ---------------------------------------------------------- heartbeats in the rig's layout

CTRL_HB = {"message": "CTRL_HB", "state": "STATE", "fault": "FAULT", "alive": "CNT",
           "states": {"INIT": "BOOTING", "READY": "STANDBY", "RUNNING": "ACTIVE",
                      "STOPPING": "HALTED", "STOPPED": "HALTED", "FAULT": "ERROR"}}
RIG_HB = {"message": "VENDOR_HB", "state": "NMT_STATE", "ok": ["OPERATIONAL"],
          "fault": "ERROR_CODE"}
HB_EXTRAS = {"CTRL_HB.NODE": 5, "CTRL_HB.CHK": "checksum:xor8"}


def test_the_controller_heartbeat_in_the_rigs_layout_decodes_with_cantools(
        tmp_path: Path) -> None:
    cfg = config(tmp_path, "status", controller_heartbeat=CTRL_HB, extras=HB_EXTRAS)
    io = io_of(cfg)
    db = cantools.database.load_file(str(VENDOR / "vendor_status.dbc"))
    for alive, (state, bits, want) in enumerate([("INIT", 0, "BOOTING"),
                                                  ("RUNNING", 0, "ACTIVE"),
                                                  ("FAULT", 512, "ERROR"),
                                                  ("FAULT", 1 << 20, "ERROR")]):
        msg = io.heartbeat(state, alive + 14, bits)
        assert msg is not None
        d = db.decode_message(msg.arbitration_id, msg.data)
        assert str(d["STATE"]) == want
        assert d["FAULT"] == min(bits, 65535)  # saturated: any fault reads non-zero
        assert d["CNT"] == (alive + 14) % 16 and d["NODE"] == 5
        data = bytes(msg.data)
        assert data[4] == data[0] ^ data[1] ^ data[2] ^ data[3]
    # the table survives the config's own round trip (write_run_config)
    assert dict(cfg.signals.as_table()["controller_heartbeat"]) == CTRL_HB


def test_the_rig_heartbeat_decides_whether_the_rig_may_be_driven(tmp_path: Path) -> None:
    io = io_of(config(tmp_path, "base", emulator_heartbeat=RIG_HB))
    db = cantools.database.load_file(str(VENDOR / "vendor_base.dbc"))
    hb = db.get_message_by_name("VENDOR_HB")

    def feed(state: int, code: int) -> bool:
        io.receive(can.Message(arbitration_id=hb.frame_id, is_extended_id=False,
                               data=hb.encode({"NMT_STATE": state, "ERROR_CODE": code,
                                               "HB_CNT": 1})))
        return io.rig_ok

    assert feed(5, 0) and io.emulator_state == 5
    assert not feed(4, 0)  # STOPPED
    assert not feed(5, 2)  # OPERATIONAL with an error code
    assert "NMT_STATE = OPERATIONAL, ERROR_CODE = 2" in io.rig_heartbeat_text()
    assert feed(5, 0)


@pytest.mark.parametrize(("role", "table", "needle"), [
    ("emulator_heartbeat", {**RIG_HB, "ok": ["RUNNING"]},
     "ok: 'RUNNING' is not a state of VENDOR_HB.NMT_STATE (its values: BOOTUP, STOPPED"),
    ("emulator_heartbeat", {**RIG_HB, "ok": []}, "ok must list the states"),
    ("emulator_heartbeat", {**RIG_HB, "fault": "ERR"}, "message VENDOR_HB has no signal 'ERR'"),
    ("emulator_heartbeat", {**RIG_HB, "timeout_s": -1}, "timeout_s must be a number >= 0"),
    ("emulator_heartbeat", {**RIG_HB, "colour": "red"}, "unknown key 'colour'"),
    ("emulator_heartbeat", {"state": "NMT_STATE", "ok": [5]}, "message (the rig's heartbeat"),
    ("emulator_heartbeat", {**RIG_HB, "message": "NO_HB"}, "no message 'NO_HB'"),
    ("controller_heartbeat", {**CTRL_HB, "states": {"RUNNING": "ACTIVE"}},
     "has no value for the controller's INIT, READY, STOPPING, STOPPED, FAULT"),
    ("controller_heartbeat", {**CTRL_HB, "states": {**CTRL_HB["states"], "IDLE": "OFF"}},
     "states: 'IDLE' is not a controller state"),
])
def test_a_heartbeat_layout_mistake_is_one_line(tmp_path: Path, role: str,
                                                table: dict[str, Any], needle: str) -> None:
    dbc = "status" if role == "controller_heartbeat" else "base"
    extras = HB_EXTRAS if role == "controller_heartbeat" else None
    lines = errors(tmp_path, dbc, **{role: table}, extras=extras)
    assert any(needle in line for line in lines), lines


def test_the_heartbeats_other_signals_need_declared_values(tmp_path: Path) -> None:
    lines = errors(tmp_path, "status", controller_heartbeat=CTRL_HB)
    assert any("CTRL_HB.NODE has no declared value" in line for line in lines), lines
    assert any("CTRL_HB.CHK has no declared value" in line for line in lines), lines


def test_a_copy_of_twinrigs_dbc_keeps_twinrigs_roles(tmp_path: Path) -> None:
    from bus import DBC_PATH

    copy = tmp_path / "elsewhere" / "my_rig.dbc"
    copy.parent.mkdir()
    copy.write_bytes(Path(DBC_PATH).read_bytes())
    toml = tmp_path / "rig.toml"
    toml.write_text(f'[bus]\ndbc = "{copy}"\n')
    cfg = load_config(toml)
    assert cfg.signals.controller_heartbeat == "HB_CONTROLLER"
    assert cfg.signals.position_ax1 == "ADC_AX1.POS_COUNTS"
