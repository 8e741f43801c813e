"""The emulator's vendor bus side: frames a user's controller would send, encoded
here with cantools (not twinrig's codec), to the commands the emulated
amplifiers get; the samples the emulator sends, decoded with cantools, in the
DBC's units and layout; lockstep through a narrow tick signal."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from bus.crc import crc8_sae_j1850
from bus.messages import AdcPressures, AdcSample, DacCommand, Heartbeat, Process, ProcessState
from emulator.daq import POS_LSB_M, PRESSURE_LSB_PA, dac_code, dac_volts
from emulator.process.bus_side import VendorSide
from emulator.process.core import EmulatorCore
from runtime.config import Config, ConfigError, load_config

DBC = """VERSION ""

NS_ :

BS_:

BU_: CTL IO

BO_ 385 POS_AX1: 6 IO
 SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CTL
 SG_ ECHO : 16|16@1+ (1,0) [0|65535] "" CTL
 SG_ CNT : 32|8@1+ (1,0) [0|255] "" CTL
 SG_ KIND : 40|8@1+ (1,0) [0|255] "" CTL

BO_ 386 POS_AX2: 6 IO
 SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CTL
 SG_ ECHO : 16|16@1+ (1,0) [0|65535] "" CTL
 SG_ CNT : 32|8@1+ (1,0) [0|255] "" CTL
 SG_ KIND : 40|8@1+ (1,0) [0|255] "" CTL

BO_ 401 PRESS_AX1: 5 IO
 SG_ P_A : 0|16@1+ (0.01,0) [0|400] "bar" CTL
 SG_ P_B : 16|16@1+ (0.01,0) [0|400] "bar" CTL
 SG_ CHK : 32|8@1+ (1,0) [0|255] "" CTL

BO_ 513 CMD_AX1: 4 CTL
 SG_ SETPOINT : 0|16@1- (1,0) [-10000|10000] "mV" IO
 SG_ ALIVE : 16|4@1+ (1,0) [0|14] "" IO
 SG_ MODE : 20|4@1+ (1,0) [1|4] "" IO
 SG_ CHK : 24|8@1+ (1,0) [0|255] "" IO

BO_ 514 CMD_AX2: 4 CTL
 SG_ SETPOINT : 0|16@1- (1,0) [-10000|10000] "mV" IO
 SG_ ALIVE : 16|4@1+ (1,0) [0|14] "" IO
 SG_ MODE : 20|4@1+ (1,0) [1|4] "" IO
 SG_ CHK : 24|8@1+ (1,0) [0|255] "" IO

BO_ 768 SYNC: 1 CTL
 SG_ COUNT : 0|8@1+ (1,0) [0|255] "" IO

BO_ 1792 RIG_HB: 2 IO
 SG_ STATE : 0|8@1+ (1,0) [0|255] "" CTL
 SG_ FAULT_CODE : 8|8@1+ (1,0) [0|255] "" CTL

VAL_ 513 MODE 1 "HOLD" 2 "SETPOINT" 3 "JOG" 4 "SERVICE" ;
VAL_ 514 MODE 1 "HOLD" 2 "SETPOINT" 3 "JOG" 4 "SERVICE" ;
"""

SIGNALS: dict[str, Any] = {
    "position_ax1": "POS_AX1.POSITION", "position_ax2": "POS_AX2.POSITION",
    "position_tick_ax1": "POS_AX1.ECHO", "position_tick_ax2": "POS_AX2.ECHO",
    "p1_ax1": "PRESS_AX1.P_A", "p2_ax1": "PRESS_AX1.P_B",
    "command_ax1": "CMD_AX1.SETPOINT", "command_ax2": "CMD_AX2.SETPOINT",
    "command_seq": "ALIVE", "emulator_heartbeat": "RIG_HB",
    "extras": {"MODE": "SETPOINT", "CHK": "checksum:crc8_j1850_id", "CNT": "alive", "KIND": 7,
               "PRESS_AX1.CHK": "checksum:xor8"},
}


def _toml(value: Any) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + " }"
    return json.dumps(value)


def config(tmp_path: Path, clock: str = "realtime", dbc: str = DBC, cycle_s: float = 0.0,
           **changes: Any) -> Config:
    (tmp_path / "rig.dbc").write_text(dbc)
    sig = {**SIGNALS, **changes}
    lines = ["[bus]", 'dbc = "rig.dbc"', "[emulator]", f"clock = {json.dumps(clock)}",
             "plant = \"arx\"", f"sample_cycle_s = {cycle_s}", "[signals]",
             *(f"{k} = {_toml(v)}" for k, v in sig.items() if v is not None)]
    (tmp_path / "rig.toml").write_text("\n".join(lines) + "\n")
    return load_config(tmp_path / "rig.toml", process="emulator")


@pytest.fixture
def db() -> Any:
    return cantools.database.load_string(DBC, "dbc")


def command(db: Any, axis: int, mv: float, alive: int, mode: int = 2,
            bad_crc: bool = False) -> can.Message:
    m = db.get_message_by_name(f"CMD_AX{axis}")
    data = bytearray(m.encode({"SETPOINT": mv, "ALIVE": alive, "MODE": mode, "CHK": 0}))
    data[3] = crc8_sae_j1850(m.frame_id.to_bytes(2, "big") + bytes(data[:3])) ^ bad_crc
    return can.Message(arbitration_id=m.frame_id, data=bytes(data), is_extended_id=False)


def test_commands_in_mv_reach_the_amplifier_in_volts(tmp_path: Path, db: Any) -> None:
    cfg = config(tmp_path)
    side = VendorSide(cfg, cfg.codec(), io.StringIO())
    for alive, mv in enumerate((-7250.0, 0.0, 4321.0, 9999.0)):  # (the DAC's top: 9.9997 V)
        rec = side.decode(command(db, 1, mv, alive))
        assert isinstance(rec, DacCommand) and rec.axis == 1
        assert rec.dac_code == dac_code(mv / 1e3)
        assert dac_volts(rec.dac_code) == pytest.approx(mv / 1e3, abs=0.5 * 20 / 65536)
    assert side.counters()["refused_alive"] == 0


def test_the_alive_counter_wraps_within_its_range_and_a_stuck_one_is_ignored(
        tmp_path: Path, db: Any) -> None:
    cfg = config(tmp_path)
    log = io.StringIO()
    side = VendorSide(cfg, cfg.codec(), log)
    got = [side.decode(command(db, 2, 1000.0, a)) for a in (12, 13, 14, 0, 1, 1, 1, 5, 6, 8)]
    ok = [isinstance(r, DacCommand) for r in got]
    # 14 -> 0 wraps ([0|14]); 1 -> 1 is stuck; 1 -> 5 jumps; 5 -> 6 and 6 -> 8 (one lost) count
    assert ok == [True, True, True, True, True, False, False, False, True, True]
    assert side.counters()["refused_alive"] == 3
    text = log.getvalue()
    assert "axis 2 command ignored: alive counter ALIVE stuck at 1" in text
    assert "axis 2 commands valid again (3 ignored" in text
    assert text.count("command ignored") == 2  # stuck, then jumped: said once each


def test_a_bad_checksum_or_constant_is_ignored(tmp_path: Path, db: Any) -> None:
    cfg = config(tmp_path)
    side = VendorSide(cfg, cfg.codec(), io.StringIO())
    assert side.decode(command(db, 1, 500.0, 0)) is not None
    assert side.decode(command(db, 1, 500.0, 1, bad_crc=True)) is None
    # the bad frame did not move the counter on: 1 again is fine
    assert side.decode(command(db, 1, 500.0, 1)) is not None
    assert side.decode(command(db, 1, 500.0, 2, mode=3)) is None  # JOG, not SETPOINT
    c = side.counters()
    assert (c["refused_checksum"], c["refused_constant"]) == (1, 1)


def test_an_enable_bit_at_0_is_a_centred_spool(tmp_path: Path) -> None:
    text = DBC.replace(' SG_ MODE : 20|4@1+ (1,0) [1|4] "" IO',
                       ' SG_ EN : 20|1@1+ (1,0) [0|1] "" IO')
    text = text.replace('VAL_ 513 MODE 1 "HOLD" 2 "SETPOINT" 3 "JOG" 4 "SERVICE" ;\n', "")
    text = text.replace('VAL_ 514 MODE 1 "HOLD" 2 "SETPOINT" 3 "JOG" 4 "SERVICE" ;\n', "")
    extras = {**SIGNALS["extras"], "EN": "enable"}
    del extras["MODE"]
    cfg = config(tmp_path, dbc=text, extras=extras)
    db = cantools.database.load_string(text, "dbc")
    side = VendorSide(cfg, cfg.codec(), log := io.StringIO())
    m = db.get_message_by_name("CMD_AX1")
    codes = []
    for alive, en in enumerate((1, 0, 0, 1)):
        data = bytearray(m.encode({"SETPOINT": 6000, "ALIVE": alive, "EN": en, "CHK": 0}))
        data[3] = crc8_sae_j1850(m.frame_id.to_bytes(2, "big") + bytes(data[:3]))
        rec = side.decode(can.Message(arbitration_id=m.frame_id, data=bytes(data),
                                      is_extended_id=False))
        assert isinstance(rec, DacCommand)
        codes.append(rec.dac_code)
    assert codes == [dac_code(6.0), dac_code(0.0), dac_code(0.0), dac_code(6.0)]
    assert side.counters()["disabled_commands"] == 2
    assert "axis 1 amplifier disabled by EN: spool centred" in log.getvalue()


def test_samples_go_out_in_the_dbc_units_and_layout(tmp_path: Path, db: Any) -> None:
    cfg = config(tmp_path)
    side = VendorSide(cfg, cfg.codec(), io.StringIO())
    frames = [AdcSample(1, 2048, 0, 0, 77), AdcSample(2, 1000, 0, 0, 77),
              AdcPressures(1, 1500, 900, 0, 77), AdcPressures(2, 1, 1, 0, 77),
              Heartbeat(Process.EMULATOR, ProcessState.RUNNING, 5, 2)]
    for round_ in range(2):
        msgs = side.encode(frames)
        out = {db.get_message_by_frame_id(m.arbitration_id).name:
               db.decode_message(m.arbitration_id, m.data) for m in msgs}
        assert set(out) == {"POS_AX1", "POS_AX2", "PRESS_AX1", "RIG_HB"}  # no PRESS_AX2 role
        assert out["POS_AX1"]["POSITION"] == pytest.approx(2048 * POS_LSB_M * 1e3, abs=0.0025)
        assert out["POS_AX2"]["POSITION"] == pytest.approx(1000 * POS_LSB_M * 1e3, abs=0.0025)
        assert out["POS_AX1"]["ECHO"] == 77 and out["POS_AX1"]["KIND"] == 7
        assert out["POS_AX1"]["CNT"] == round_  # an alive counter per message
        assert out["PRESS_AX1"]["P_A"] == pytest.approx(1500 * PRESSURE_LSB_PA / 1e5, abs=0.005)
        assert out["PRESS_AX1"]["P_B"] == pytest.approx(900 * PRESSURE_LSB_PA / 1e5, abs=0.005)
        press = next(bytes(m.data) for m in msgs if m.arbitration_id == 401)
        assert press[4] == press[0] ^ press[1] ^ press[2] ^ press[3]
        assert out["RIG_HB"]["STATE"] == int(ProcessState.RUNNING)
        assert out["RIG_HB"]["FAULT_CODE"] == 2


def test_lockstep_through_a_narrow_tick_signal(tmp_path: Path, db: Any) -> None:
    cfg = config(tmp_path, clock="lockstep", tick="SYNC.COUNT")
    codec = cfg.codec()
    side = VendorSide(cfg, codec, io.StringIO(), lockstep=True)
    core = EmulatorCore(cfg, io.StringIO(), sample_cycle_ticks=side.sample_cycle_ticks())
    sync = db.get_message_by_name("SYNC")
    for k in range(300):  # past the 8-bit signal's wrap
        core.on_frame(side.decode(can.Message(arbitration_id=sync.frame_id,
                                              data=sync.encode({"COUNT": k % 256}),
                                              is_extended_id=False)))
        for axis in (1, 2):
            rec = side.decode(command(db, axis, 0.0, k % 15))
            assert rec is not None
            core.on_frame(rec)
        assert core.lockstep_ready(), k
        core.lockstep_advance()
        answer = side.encode(core.outbox)
        core.outbox.clear()
        echoes = {db.get_message_by_frame_id(m.arbitration_id).name:
                  db.decode_message(m.arbitration_id, m.data)["ECHO"]
                  for m in answer if m.arbitration_id in (385, 386)}
        assert echoes == {"POS_AX1": k, "POS_AX2": k}
    assert core.served_tick == 299


@pytest.mark.parametrize(("changes", "needle"), [
    ({"extras": {**SIGNALS["extras"], "CNT": None}}, "POS_AX1.CNT, POS_AX2.CNT has no declared"),
    ({"extras": {**SIGNALS["extras"], "KIND": "enable"}}, "'enable' is for a command message"),
    ({"position_ax1": "POS_AX1.POS"}, "message POS_AX1 has no signal 'POS'"),
])
def test_emulator_mistakes_are_one_line(tmp_path: Path, changes: dict[str, Any],
                                        needle: str) -> None:
    if "extras" in changes:
        changes = {"extras": {k: v for k, v in changes["extras"].items() if v is not None}}
    with pytest.raises(ConfigError) as exc:
        config(tmp_path, **changes)
    lines = str(exc.value).splitlines()
    assert len(lines) == 1 and needle in lines[0], lines


def test_the_controller_reads_the_same_file(tmp_path: Path) -> None:
    """One deployment file serves both ends: the sample extras are the emulator's."""
    config(tmp_path)
    cfg = load_config(tmp_path / "rig.toml", {"controller.clock": "realtime"})
    assert cfg.signals.extras == config(tmp_path).signals.extras


def test_pressures_go_out_only_where_mapped(tmp_path: Path) -> None:
    extras = {k: v for k, v in SIGNALS["extras"].items() if k != "PRESS_AX1.CHK"}
    cfg = config(tmp_path, p1_ax1=None, p2_ax1=None, extras=extras)
    side = VendorSide(cfg, cfg.codec(), io.StringIO())
    assert not side.has_pressures
    assert side.encode([AdcPressures(1, 1500, 900, 0, 77)]) == []
    cfg = config(tmp_path)
    assert VendorSide(cfg, cfg.codec(), io.StringIO()).has_pressures


def test_the_sample_cycle(tmp_path: Path) -> None:
    cfg = config(tmp_path)
    assert VendorSide(cfg, cfg.codec(), io.StringIO()).sample_cycle_ticks() == 5
    cfg = config(tmp_path, cycle_s=0.002)
    assert VendorSide(cfg, cfg.codec(), io.StringIO()).sample_cycle_ticks() == 2
    text = DBC + 'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;\nBA_ "GenMsgCycleTime" BO_ 385 10;\n'
    cfg = config(tmp_path, dbc=text)
    assert VendorSide(cfg, cfg.codec(), io.StringIO()).sample_cycle_ticks() == 10
    with pytest.raises(ConfigError) as exc:
        config(tmp_path, cycle_s=0.0025)
    assert str(exc.value).count("\n") == 0 and "sample_cycle_s must be a whole" in str(exc.value)
