"""A user's own controller: a P position loop per axis on a vendor's DBC.

The independent party of "test your own controller": what a control engineer
points at `twinrig emulator --config rig.toml` to HIL-test a controller that
speaks only the rig's DBC. Written with python-can, cantools and numpy only
(the tests check it imports nothing of twinrig); the Zenoh transport through
python-can's ``can.Bus(interface="zenoh")``, the public plugin.

Its DBC family (``dbc_text(...)``)::

    0x181 / 0x182  POS_AX1 / POS_AX2      POSITION (m, or mm), SAMPLE_CNT (8 bit)
    0x191 / 0x192  PRESS_AX1 / PRESS_AX2  P_A, P_B (bar), CHK (xor of bytes 0-3)   [pressures]
    0x201 / 0x202  VALVE_CMD_AX1 / _AX2   SETPOINT (V, or % of 10 V), ALIVE (8 bit),
                                          ENABLE (1 bit)                           [enable]

The controller runs a script of phases (``--script`` JSON), every 5 ms per
axis: ``{"s": duration, "target_mm": [r1, r2]}`` (P loop: u = kp (r - y),
clamped to +-10 V) or ``{"s": duration, "volts": [u1, u2]}`` (open loop);
``"enable": 0`` sends the ENABLE bit at 0, ``"freeze_alive": true`` repeats the
last alive counter. Setpoints in % are sent as volts * 10 (100 % = 10 V).
Every period is recorded (time, phase, positions and pressures as read and in
SI, commands as sent) and written as CSV + a JSON summary.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np

PERIOD_S = 0.005
COLUMNS = ("t_s", "phase", "y1_read", "y2_read", "y1_m", "y2_m", "pa1_bar", "pb1_bar",
           "pa2_bar", "pb2_bar", "u1_v", "u2_v", "sent1", "sent2", "alive", "enable")


def dbc_text(position_unit: str = "m", command_unit: str = "V", enable: bool = True,
             pressures: bool = False) -> str:
    """The DBC of the rig this controller was written for."""
    if position_unit == "mm":
        pos = ' SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" RIG'
    else:
        pos = ' SG_ POSITION : 0|16@1+ (5e-06,0) [0|0.25] "m" RIG'
    if command_unit == "%":
        sp = ' SG_ SETPOINT : 0|16@1- (0.01,0) [-100|100] "%" VALVE'
    else:
        sp = ' SG_ SETPOINT : 0|16@1- (0.001,0) [-10|10] "V" VALVE'
    lines = ['VERSION "own controller 1.0"', "", "NS_ :", "", "BS_:", "",
             "BU_: PLC RIG VALVE", ""]
    for axis in (1, 2):
        lines += [f"BO_ {0x180 + axis} POS_AX{axis}: 3 RIG",
                  pos.replace("RIG", "PLC"),
                  ' SG_ SAMPLE_CNT : 16|8@1+ (1,0) [0|255] "" PLC', ""]
        if pressures:
            lines += [f"BO_ {0x190 + axis} PRESS_AX{axis}: 5 RIG",
                      ' SG_ P_A : 0|16@1+ (0.01,0) [0|400] "bar" PLC',
                      ' SG_ P_B : 16|16@1+ (0.01,0) [0|400] "bar" PLC',
                      ' SG_ CHK : 32|8@1+ (1,0) [0|255] "" PLC', ""]
        lines += [f"BO_ {0x200 + axis} VALVE_CMD_AX{axis}: 4 PLC", sp,
                  ' SG_ ALIVE : 16|8@1+ (1,0) [0|255] "" VALVE']
        if enable:
            lines.append(' SG_ ENABLE : 24|1@1+ (1,0) [0|1] "" VALVE')
        lines.append("")
    return "\n".join(lines) + "\n"


class OwnController:
    def __init__(self, dbc: str, bus: can.BusABC, kp_v_m: float, script: list[dict[str, Any]]):
        self.db = cantools.database.load_file(dbc, strict=True)
        self.bus = bus
        self.kp = kp_v_m
        self.script = script
        pos = self.db.get_message_by_name("POS_AX1").get_signal_by_name("POSITION")
        self.pos_to_m = 1e-3 if pos.unit == "mm" else 1.0
        sp = self.db.get_message_by_name("VALVE_CMD_AX1").get_signal_by_name("SETPOINT")
        self.percent = sp.unit == "%"
        self.has_enable = "ENABLE" in {s.name for s in
                                       self.db.get_message_by_name("VALVE_CMD_AX1").signals}
        self.ids = {m.frame_id: m for m in self.db.messages}
        self.read: dict[str, float] = {}
        self.bad_checksums = 0
        self.rows: list[tuple[float, ...]] = []
        self.first_read: list[float] = []
        self.alive = 0

    def receive(self, msg: can.Message) -> None:
        m = self.ids.get(msg.arbitration_id)
        if m is None or msg.is_extended_id or not m.senders or m.senders[0] != "RIG":
            return
        data = bytes(msg.data)
        if m.name.startswith("PRESS") and data[4] != data[0] ^ data[1] ^ data[2] ^ data[3]:
            self.bad_checksums += 1
            return
        values = m.decode(data, decode_choices=False)
        axis = m.name[-1]
        if m.name.startswith("POS"):
            self.read[f"y{axis}"] = float(values["POSITION"])
        else:
            self.read[f"pa{axis}"] = float(values["P_A"])
            self.read[f"pb{axis}"] = float(values["P_B"])

    def wait_for_samples(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.receive(msg)
            if "y1" in self.read and "y2" in self.read:
                self.first_read = [self.read["y1"], self.read["y2"]]
                return True
        return False

    def send(self, u: list[float], enable: int) -> list[float]:
        sent = []
        for axis, volts in ((1, u[0]), (2, u[1])):
            volts = min(max(volts, -10.0), 10.0)
            value = volts * 10.0 if self.percent else volts
            values: dict[str, float] = {"SETPOINT": round(value, 2), "ALIVE": self.alive}
            if self.has_enable:
                values["ENABLE"] = enable
            m = self.db.get_message_by_name(f"VALVE_CMD_AX{axis}")
            self.bus.send(can.Message(arbitration_id=m.frame_id, data=m.encode(values),
                                      is_extended_id=False))
            sent.append(value)
        return sent

    def run(self, stop: list[bool]) -> None:
        t0 = time.monotonic()
        deadline = t0
        ends = np.cumsum([float(p["s"]) for p in self.script])
        while not stop:
            now = time.monotonic()
            if now < deadline:
                msg = self.bus.recv(timeout=deadline - now)
                if msg is not None:
                    self.receive(msg)
                continue
            t = deadline - t0
            k = int(np.searchsorted(ends, t, side="right"))
            if k >= len(self.script):
                break
            phase = self.script[k]
            y = [self.read["y1"] * self.pos_to_m, self.read["y2"] * self.pos_to_m]
            if "target_mm" in phase:
                u = [self.kp * (phase["target_mm"][i] / 1e3 - y[i]) for i in (0, 1)]
            else:
                u = [float(v) for v in phase["volts"]]
            if not phase.get("freeze_alive", False):
                self.alive = (self.alive + 1) % 256
            enable = int(phase.get("enable", 1))
            sent = self.send(u, enable)
            self.rows.append((t, k, self.read["y1"], self.read["y2"], y[0], y[1],
                              self.read.get("pa1", math.nan), self.read.get("pb1", math.nan),
                              self.read.get("pa2", math.nan), self.read.get("pb2", math.nan),
                              u[0], u[1], sent[0], sent[1], self.alive, enable))
            deadline += PERIOD_S
            if time.monotonic() - deadline > 0.05:  # far behind: no burst to catch up
                deadline = time.monotonic()

    def write(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        with (out / "periods.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            w.writerows(self.rows)
        (out / "summary.json").write_text(json.dumps(
            {"first_read": self.first_read, "bad_checksums": self.bad_checksums,
             "periods": len(self.rows)}))


def read_periods(out: Path) -> dict[str, np.ndarray]:
    data = np.loadtxt(out / "periods.csv", delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(COLUMNS)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--dbc", required=True)
    p.add_argument("--bus-kwargs", default="{}", help="JSON: can.Bus(**kwargs)")
    p.add_argument("--kp", type=float, default=1500.0, help="P gain, V/m")
    p.add_argument("--script", required=True, help="JSON list of phases")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    stop: list[bool] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    bus = can.Bus(**json.loads(a.bus_kwargs))
    ctl = OwnController(a.dbc, bus, a.kp, json.loads(a.script))
    try:
        if not ctl.wait_for_samples(20.0):
            print("no position frames from the rig", file=sys.stderr)
            return 1
        print("READY own_controller", flush=True)
        ctl.run(stop)
        # what a careful controller does at the end: 0 V, disabled
        for _ in range(4):
            ctl.send([0.0, 0.0], 0)
            time.sleep(PERIOD_S)
    finally:
        bus.shutdown()
        ctl.write(Path(a.out))
    print(f"DONE own_controller periods={len(ctl.rows)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
