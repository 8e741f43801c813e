"""The OPC UA tags as the scanning process works them out and sends them: only what
changed (NaN equal to NaN, in lists too), JSON both ways, and the settings handed to
the server's process read back equal."""

from __future__ import annotations

import json
import math

from emulator.station import Station
from supervisor.interlocks import ALARM_NAMES
from supervisor.opcua_config import OpcUaConfig, OpcUser, from_json, to_json
from supervisor.opcua_tags import changed, tag_values
from supervisor.state_machine import Command
from twinrig.station_link import StationLink


def test_changed_sends_only_what_moved() -> None:
    nan = math.nan
    last: dict[str, object] = {}
    first = {"a": 1, "b": nan, "c": [nan, 2.0], "d": "x"}
    assert changed(first, last) == first
    assert changed({"a": 1, "b": float("nan"), "c": [float("nan"), 2.0], "d": "x"}, last) == {}
    assert changed({"a": 2, "b": nan, "c": [1.0, 2.0], "d": "x"}, last) == {
        "a": 2, "c": [1.0, 2.0]}
    assert last == {"a": 2, "b": last["b"], "c": [1.0, 2.0], "d": "x"}


def test_tag_values_of_a_scan_go_through_json_and_follow_the_sequence() -> None:
    link = StationLink(Station(pressurised=False, start_pos_m=(0.03, 0.03)))
    out = link.scan([Command.estop()])
    values = tag_values(out, link.inputs, link.telemetry())
    back = json.loads(json.dumps(values))
    assert back.keys() == values.keys()
    assert back["Supervisor.StateName"] == "ESTOP" and back["Alarms.Active"] == [
        "ESTOP_COMMAND"]
    assert back["Alarms.ESTOP_COMMAND.Latched"] is True
    assert all(f"Alarms.{n}.Latched" in back for n in ALARM_NAMES)
    assert abs(back["Axis1.Position_m"] - 0.03) < 5e-4
    assert math.isnan(back["Supervisor.ProfileTime_s"])  # NaN survives the pipe
    sent: dict[str, object] = {}
    changed(back, sent)
    again = link.scan()
    diff = changed(json.loads(json.dumps(tag_values(again, link.inputs, link.telemetry()))),
                   sent)
    assert "Supervisor.ScanCount" in diff and "Supervisor.StateName" not in diff


def test_the_settings_read_back_equal() -> None:
    cfg = OpcUaConfig(port=4850, users=(OpcUser.with_password("op", "pw"),),
                      security=("None", "Basic256Sha256_Sign"), pki_dir="/tmp/pki",
                      anonymous_read=False)
    assert from_json(json.loads(json.dumps(to_json(cfg)))) == cfg
