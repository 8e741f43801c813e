"""The emulator's twinrig bus side: PLC_DO switches pumps, unloading valves and
amplifiers, so besides its CRC its SCAN_CNT must move on; PLC_DI goes out with a
counter +1 per frame (what the supervisor checks)."""

from __future__ import annotations

from io import StringIO

from bus.codec import Codec
from bus.messages import PlcInputs, PlcOutputs
from emulator.process.bus_side import TwinrigSide
from emulator.process.core import EmulatorCore
from runtime.config import load_config

CODEC = Codec()
ON = dict(motor_contactor_ax1=True, motor_contactor_ax2=True, unload_valve_ax1=True,
          unload_valve_ax2=True, amp_enable_ax1=True, amp_enable_ax2=True)


def test_a_plc_do_whose_counter_does_not_move_on_is_refused_counted_and_said_once() -> None:
    log = StringIO()
    side = TwinrigSide(CODEC, log)
    seq = [PlcOutputs(**ON, scan_cnt=n) for n in (1, 3, 5)]
    seq += [PlcOutputs(scan_cnt=5)] * 3  # a replayed or stuck frame, all off: CRC right
    seq += [PlcOutputs(scan_cnt=140)]  # a stray frame (its CRC right by chance)
    seq += [PlcOutputs(**ON, scan_cnt=7)]
    got = [side.decode(f.to_message(CODEC)) for f in seq]
    assert got[:3] == seq[:3] and got[3:7] == [None] * 4 and got[7] == seq[7]
    assert side.counters() == {"refused_counter": 4}
    assert log.getvalue().splitlines() == [
        "emulator: frame refused: PLC_DO SCAN_CNT stuck at 5",
        "emulator: PLC_DO SCAN_CNT moves on again (4 frames refused: PLC_DO SCAN_CNT "
        "stuck at 5)"]


def test_the_check_off_takes_every_frame_with_a_right_crc() -> None:
    side = TwinrigSide(CODEC, StringIO(), check_counter=False)
    f = PlcOutputs(scan_cnt=5)
    assert [side.decode(f.to_message(CODEC)) for _ in range(3)] == [f] * 3
    assert side.counters() == {}


def test_plc_di_counts_its_frames() -> None:
    core = EmulatorCore(load_config(None, {"emulator.clock": "realtime"}))
    for _ in range(300):
        core.realtime_tick(1)
    counts = [f.scan_cnt for f in core.outbox if isinstance(f, PlcInputs)]
    assert counts == [n & 0xFF for n in range(1, 31)]  # one every 10 ms, +1 each
