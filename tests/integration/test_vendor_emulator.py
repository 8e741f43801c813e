"""Test your own controller: `twinrig emulator --config rig.toml` presents the
emulated rig through a vendor DBC, and a user's controller that speaks only
that DBC (tests/integration/vendor_controller.py: python-can, cantools and
numpy; nothing of twinrig) closes its loop on it.

Each run writes the DBC and a deployment config as a user would, starts the
emulator and the user's controller as two processes on Zenoh (loopback,
explicit endpoints, realtime: the user's DBC has no lockstep tick), and
judges by what the user's controller read off the bus, in its own units.
Last, the same deployment file on both ends in lockstep (the tick roles
mapped): `twinrig controller` against `twinrig emulator` through a vendor DBC.
"""

from __future__ import annotations

import ast
import json
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from emulator.params import RigParams
from tests.integration.runtime_helpers import ROOT, free_port, read_until, reaped, twinrig
from tests.integration.vendor_controller import dbc_text, read_periods
from tests.unit.emulator.test_vendor_bus_side import DBC as UNIT_DBC
from tests.unit.emulator.test_vendor_bus_side import SIGNALS as UNIT_SIGNALS

pytestmark = pytest.mark.timeout(90)

HERE = Path(__file__).resolve().parent
CONTROLLER = HERE / "vendor_controller.py"
PERIOD_S = 0.005
KP_V_M = 1500.0  # the user's P gain
START_MM = 20.0
WATCHDOG_S = 0.015  # [emulator] command_timeout_s, the default
SPOOL_TAU_S = tuple(RigParams().axis(a).spool_tau_s for a in (1, 2))


def roles(pressures: bool = False, enable: bool = True) -> dict[str, Any]:
    table: dict[str, Any] = {
        "position_ax1": "POS_AX1.POSITION", "position_ax2": "POS_AX2.POSITION",
        "command_ax1": "VALVE_CMD_AX1.SETPOINT", "command_ax2": "VALVE_CMD_AX2.SETPOINT",
        "command_seq": "ALIVE"}
    extras: dict[str, Any] = {"SAMPLE_CNT": "alive"}
    if enable:
        extras["ENABLE"] = "enable"
    if pressures:
        table |= {"p1_ax1": "PRESS_AX1.P_A", "p2_ax1": "PRESS_AX1.P_B",
                  "p1_ax2": "PRESS_AX2.P_A", "p2_ax2": "PRESS_AX2.P_B"}
        extras["CHK"] = "checksum:xor8"
    table["extras"] = extras
    return table


def _toml(value: Any) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + " }"
    return json.dumps(value)


def write_config(path: Path, dbc: Path, port: int, sig: dict[str, Any],
                 emulator: dict[str, Any] | None = None) -> Path:
    emu = {"transport": f"zenoh:vendor?listen=tcp/127.0.0.1:{port}", "clock": "realtime",
           "start_mm": START_MM, **(emulator or {})}
    lines = ["[bus]", f"dbc = {json.dumps(str(dbc))}", "[emulator]",
             *(f"{k} = {_toml(v)}" for k, v in emu.items()), "[signals]",
             *(f"{k} = {_toml(v)}" for k, v in sig.items())]
    path.write_text("\n".join(lines) + "\n")
    return path


@dataclass
class Run:
    periods: dict[str, np.ndarray]
    summary: dict[str, Any]
    stopped: dict[str, str]
    log: str

    def phase(self, k: int) -> np.ndarray:
        return self.periods["phase"] == k

    def y_m(self, axis: int) -> np.ndarray:
        return self.periods[f"y{axis}_m"]


def run_own_controller(tmp_path: Path, script: list[dict[str, Any]], *,
                       position_unit: str = "m", command_unit: str = "V",
                       enable: bool = True, pressures: bool = False) -> Run:
    tmp_path.mkdir(parents=True, exist_ok=True)
    dbc = tmp_path / "rig.dbc"
    dbc.write_text(dbc_text(position_unit, command_unit, enable=enable, pressures=pressures))
    port = free_port()
    cfg = write_config(tmp_path / "rig.toml", dbc, port, roles(pressures, enable))
    out = tmp_path / "own"
    kwargs = {"interface": "zenoh", "channel": "vendor", "connect": [f"tcp/127.0.0.1:{port}"]}
    emu = twinrig("emulator", "--config", str(cfg))
    with reaped(emu):
        read_until(emu, "READY emulator", 60)
        own = subprocess.Popen(
            [sys.executable, str(CONTROLLER), "--dbc", str(dbc), "--bus-kwargs",
             json.dumps(kwargs), "--kp", str(KP_V_M), "--script", json.dumps(script),
             "--out", str(out)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        with reaped(own):
            total = sum(p["s"] for p in script)
            rc = own.wait(total + 30)
            assert own.stderr is not None
            own_err = own.stderr.read()
            assert rc == 0, own_err
        emu.send_signal(signal.SIGINT)
        line = read_until(emu, "STOPPED emulator", 20)
        assert emu.wait(20) == 0
        assert emu.stderr is not None
        log = emu.stderr.read()
    assert "Traceback" not in log, log
    stopped = dict(item.partition("=")[::2] for item in line.split()[2:])
    return Run(read_periods(out), json.loads((out / "summary.json").read_text()), stopped, log)


def settled_error_bound_m(axis: int) -> float:
    """A P loop on a valve with a dead-zone stops where the command enters the band:
    |r - y| = b / kp (b the break-point on the side it approaches from), less what
    the rod coasts in on (the spool's lag), plus the 12-bit position sensor's LSB
    and noise. The bound uses the larger break-point of the axis."""
    dz = RigParams().axis(axis).deadzone
    b_v = max(abs(dz.b_r_v), abs(dz.b_l_v))
    lsb_m = 0.2 / 4096
    return b_v / KP_V_M + 3 * lsb_m


# --------------------------------------------------------------------------- the harness


def test_the_controller_imports_nothing_of_twinrig() -> None:
    tree = ast.parse(CONTROLLER.read_text())
    allowed = {"can", "cantools", "numpy"} | set(sys.stdlib_module_names)
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "no relative imports"
            roots.add((node.module or "").split(".")[0])
    assert roots <= allowed, f"vendor_controller.py imports {sorted(roots - allowed)}"


# --------------------------------------------------------------------------- the loop


def test_own_p_loop_follows_its_setpoints_and_honours_enable_and_alive(tmp_path: Path) -> None:
    script = [
        {"s": 0.4, "volts": [0.0, 0.0]},  # 0: 0 V, enabled
        {"s": 0.4, "volts": [7.0, 7.0], "enable": 0},  # 1: 7 V, disabled: no motion
        {"s": 1.4, "target_mm": [60.0, 60.0]},  # 2: step 20 -> 60 mm
        {"s": 0.2, "target_mm": [180.0, 180.0]},  # 3: on the way to 180 mm...
        {"s": 0.3, "target_mm": [180.0, 180.0], "freeze_alive": True},  # 4: counter frozen
        {"s": 1.2, "target_mm": [120.0, 120.0]},  # 5: counting again: to 120 mm
    ]
    run = run_own_controller(tmp_path, script, pressures=True)
    p = run.periods
    t = p["t_s"]
    for axis in (1, 2):
        y = run.y_m(axis)
        # 1: 7 V with ENABLE = 0 moves a rod no more than 0 V does (the chambers settle
        # through the centred spool's leakage after the start); enabled, 7 V moves it
        # at ~0.1 m/s
        v0 = float(np.polyfit(t[run.phase(0)], y[run.phase(0)], 1)[0])
        moved = float(np.polyfit(t[run.phase(1)], y[run.phase(1)], 1)[0])
        assert abs(moved) <= abs(v0) + 1e-3, (f"axis {axis} moved {moved * 1e3:.2f} mm/s "
                                              f"while disabled ({v0 * 1e3:.2f} at 0 V)")
        # 2: the step settles within the dead-zone's band of the P loop
        err = abs(60e-3 - float(np.median(y[run.phase(2)][-20:])))
        bound = settled_error_bound_m(axis)
        assert err <= bound, (f"axis {axis}: {err * 1e3:.2f} mm from 60 mm after the step "
                              f"(bound {bound * 1e3:.2f} mm)")
        # 4: the counter freezes while the rod moves: the commands are ignored and the
        # watchdog centres the spool, so the rod stops within the watchdog time, plus
        # the spool's lag (3 time constants) and 3 periods (a sample's age, transport)
        frozen = run.phase(4)
        tf, yf = t[frozen], y[frozen]
        v_before = float(np.polyfit(t[run.phase(3)][-10:], y[run.phase(3)][-10:], 1)[0])
        assert v_before > 0.02, f"axis {axis} was not moving before the freeze ({v_before})"
        # speed over 25 ms windows (one sensor LSB in a period would read as 10 mm/s)
        slopes = [abs(float(np.polyfit(tf[i:i + 6], yf[i:i + 6], 1)[0]))
                  for i in range(len(tf) - 6)]
        still = [i for i, v in enumerate(slopes) if v < 0.05 * v_before]
        assert still, f"axis {axis} never stopped on a frozen counter"
        took = float(tf[still[0]] - tf[0])
        limit = WATCHDOG_S + 3 * SPOOL_TAU_S[axis - 1] + 3 * PERIOD_S
        assert took <= limit, (f"axis {axis} stopped {took * 1e3:.0f} ms after the counter "
                               f"froze (limit {limit * 1e3:.0f} ms)")
        creep = float(np.polyfit(tf[still[0]:], yf[still[0]:], 1)[0])
        assert abs(creep) < 0.02 * v_before, f"axis {axis} crept at {creep * 1e3:.1f} mm/s"
        # 5: counting again, the loop drives on (the freeze latched nothing)
        err4 = abs(120e-3 - float(np.median(y[run.phase(5)][-20:])))
        assert err4 <= bound, f"axis {axis}: {err4 * 1e3:.2f} mm from 120 mm"
        print(f"axis {axis}: disabled {moved * 1e3:.2f} mm/s (0 V: {v0 * 1e3:.2f}); step "
              f"error {err * 1e3:.2f} / {err4 * 1e3:.2f} mm (bound {bound * 1e3:.2f}); "
              f"{v_before * 1e3:.0f} mm/s at the freeze, stopped after {took * 1e3:.0f} ms "
              f"(limit {limit * 1e3:.0f}), then {creep * 1e3:.2f} mm/s")
    # the pressures where mapped: in bar, checksummed, within the supply
    for col in ("pa1_bar", "pb1_bar", "pa2_bar", "pb2_bar"):
        bar = p[col][~np.isnan(p[col])]
        assert bar.size > 100 and np.all(bar >= 0.0) and np.all(bar <= 56.0), (col, bar)
        assert float(np.max(bar)) > 5.0, (col, float(np.max(bar)))
    assert run.summary["bad_checksums"] == 0
    # the emulator's own account: ignored commands counted, watchdog trips logged
    s = run.stopped
    assert int(s["refused_alive"]) >= 0.3 / PERIOD_S * 2 * 0.8, s
    assert int(s["watchdog_trips"]) >= 2, s
    assert int(s["disabled_commands"]) >= 0.4 / PERIOD_S * 2 * 0.8, s
    for axis in (1, 2):
        assert f"emulator: axis {axis} command ignored: alive counter ALIVE stuck at" in run.log
        assert f"emulator: command timeout axis {axis}" in run.log
        assert f"emulator: axis {axis} commands valid again" in run.log
        assert f"emulator: axis {axis} amplifier disabled by ENABLE" in run.log


def _speed_m_s(run: Run, axis: int, phase: int, skip_s: float = 0.08) -> float:
    p = run.periods
    sel = run.phase(phase)
    t, y = p["t_s"][sel], run.y_m(axis)[sel]
    keep = t >= t[0] + skip_s  # past the spool's lag and the pressures' build-up
    return float(np.polyfit(t[keep], y[keep], 1)[0])


def test_percent_commands_and_mm_positions(tmp_path: Path) -> None:
    script = [{"s": 0.1, "volts": [0.0, 0.0]}, {"s": 0.35, "volts": [5.0, -5.0]}]
    pct = run_own_controller(tmp_path / "pct", script, position_unit="mm", command_unit="%",
                             enable=False)
    volts = run_own_controller(tmp_path / "v", script, enable=False)
    # mm arrive as mm (and m as m): the rods start where the emulator put them (and
    # creep ~1 mm/s as the chambers settle, in the second the user's controller starts)
    assert pct.summary["first_read"] == pytest.approx([START_MM, START_MM], abs=1.0)
    assert volts.summary["first_read"] == pytest.approx([START_MM / 1e3] * 2, abs=1e-3)
    assert np.all(pct.periods["sent1"][pct.phase(1)] == 50.0)  # the user sent 50 %
    for axis in (1, 2):
        v_pct, v_volt = _speed_m_s(pct, axis, 1), _speed_m_s(volts, axis, 1)
        assert abs(v_volt) > 0.01, f"axis {axis}: 5 V moved at {v_volt * 1e3:.1f} mm/s"
        assert v_pct == pytest.approx(v_volt, rel=0.05), (
            f"axis {axis}: 50 % moved at {v_pct * 1e3:.2f} mm/s, 5 V at {v_volt * 1e3:.2f}")
        print(f"axis {axis}: 50 % -> {v_pct * 1e3:.2f} mm/s, 5 V -> {v_volt * 1e3:.2f} mm/s")


# --------------------------------------------------------------------------- refused at load


@pytest.mark.parametrize(("case", "needle"), [
    ("missing_signal", "POSITION_MM"),
    ("unit", "degC"),
    ("lockstep", "realtime only"),
])
def test_mistakes_are_one_line_at_load(tmp_path: Path, case: str, needle: str) -> None:
    dbc = tmp_path / "rig.dbc"
    text = dbc_text()
    sig = roles()
    emulator: dict[str, Any] = {}
    if case == "missing_signal":
        sig["position_ax2"] = "POS_AX2.POSITION_MM"
    elif case == "unit":
        text = text.replace('[0|0.25] "m"', '[0|0.25] "degC"', 1)  # POS_AX1's
    else:
        emulator["clock"] = "lockstep"
    dbc.write_text(text)
    cfg = write_config(tmp_path / "rig.toml", dbc, free_port(), sig, emulator)
    out = subprocess.run([sys.executable, "-m", "twinrig.cli", "emulator", "--config",
                          str(cfg)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert len(lines) == 1 and needle in lines[0], out.stderr


# --------------------------------------------------------------------------- one file, both ends


def test_lockstep_both_ends_through_the_vendor_dbc(tmp_path: Path) -> None:
    """With the tick roles mapped a vendor DBC runs lockstep: `twinrig controller` and
    `twinrig emulator` on the same deployment file (mm, mV, a 4-bit alive counter, a
    constant, a CRC, an 8-bit tick that wraps twice in the run)."""
    (tmp_path / "rig.dbc").write_text(UNIT_DBC)
    port = free_port()
    theta1 = [-1.118, 0.1751, -0.1332, 0.0761, 4.437e-05, 1.81e-05, 1.099e-06, -6.873e-07]
    theta2 = [-1.003, 0.03041, -0.01021, -0.0172, 5.795e-05, 1.504e-06, -1.342e-05, 3.025e-05]
    tables: dict[str, dict[str, Any]] = {
        "bus": {"dbc": "rig.dbc"},
        "emulator": {"clock": "lockstep", "start_mm": 0.0,
                     "transport": f"zenoh:v?listen=tcp/127.0.0.1:{port}"},
        "controller": {"clock": "lockstep", "scenario": "step", "duration_s": 3.0,
                       "transport": f"zenoh:v?connect=tcp/127.0.0.1:{port}",
                       "out": str(tmp_path / "ctl"), "plots": False,
                       "theta1": theta1, "theta2": theta2},
        "signals": {**UNIT_SIGNALS, "tick": "SYNC.COUNT", "emulator_heartbeat": ""},
    }
    lines = []
    for name, table in tables.items():
        lines += [f"[{name}]", *(f"{k} = {_toml(v)}" for k, v in table.items())]
    cfg = tmp_path / "rig.toml"
    cfg.write_text("\n".join(lines) + "\n")
    emu = twinrig("emulator", "--config", str(cfg))
    with reaped(emu):
        read_until(emu, "READY emulator", 60)
        ctl = twinrig("controller", "--config", str(cfg))
        with reaped(ctl):
            assert ctl.wait(60) == 0, ctl.stderr.read() if ctl.stderr else ""
        emu.send_signal(signal.SIGINT)
        line = read_until(emu, "STOPPED emulator", 20)
        assert emu.wait(20) == 0
    s = dict(item.partition("=")[::2] for item in line.split()[2:])
    assert s["periods"] == "600" and s["rejected"] == "0", s
    assert all(s[k] == "0" for k in ("refused_checksum", "refused_alive", "refused_constant")), s
    m = json.loads((tmp_path / "ctl" / "metrics.json").read_text())
    assert m["completed"] is True and m["clock"] == "lockstep", m
    worst = max(m["tracking_error"][a]["max_abs_m"] for a in ("axis1", "axis2"))
    assert worst <= 1.5e-3, m["tracking_error"]
    print(f"lockstep through the vendor DBC: tracking max {worst * 1e3:.2f} mm, sync max "
          f"{m['sync_error']['max_abs_m'] * 1e3:.2f} mm")
