"""Worst-case bus load of the CANopen schedule, against a count by hand and against the
PDO lengths canopen reads from the shipped EDS files."""

from __future__ import annotations

import canopen
import pytest

from bus.canopen import dictionary as cd
from bus.canopen.load import DEFAULT_NODES, canopen_bus_load, frames_per_period

pytestmark = pytest.mark.timeout(30)


def test_the_schedule_by_hand() -> None:
    load = canopen_bus_load()
    # per 5 ms: SYNC 55 bits; valve TPDO1 and RPDO1 4 bytes (95 bits) x 2 each; encoder
    # TPDO1 6 bytes (115) x 2; io TPDO1 and TPDO2 7 bytes (125) x 2; io RPDO1 1 byte (65)
    per_period = 55 + 4 * 95 + 2 * 115 + 2 * 125 + 65
    heartbeats = 6 * 65  # five devices and the master, every 50 ms
    assert per_period == 980
    assert load.bits_per_s == pytest.approx(per_period / 0.005 + heartbeats / 0.050)
    assert load.load == pytest.approx(0.2038)
    assert frames_per_period(load) == pytest.approx(10 + 6 / 10)
    assert load.load < 0.5
    assert canopen_bus_load(period_s=0.010).load == pytest.approx(
        (per_period / 0.010 + heartbeats / 0.050) / 1e6)


def test_frame_lengths_are_the_eds_mappings() -> None:
    load = canopen_bus_load()
    by_id = {m.frame_id: m.dlc for m in load.messages}
    for kind, node_id in DEFAULT_NODES.values():
        od = canopen.import_od(str(cd.eds_path(kind)), node_id)
        for com in [i for i in od if 0x1400 <= i < 0x1600 or 0x1800 <= i < 0x1A00]:
            cob = od[com][1].default
            if cob & cd.PDO_NOT_VALID:
                assert cob & 0x7FF not in by_id
                continue
            mapping = od[com + 0x200]
            bits = sum(mapping[n].default & 0xFF for n in range(1, mapping[0].default + 1))
            assert by_id[cob] == bits // 8
