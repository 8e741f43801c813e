"""Drop-in deployment: `twinrig controller --config rig.toml`, unchanged, against a
fake vendor rig with its own DBC (tests/integration/vendor_rig.py: python-can,
cantools, numpy and scipy only; nothing of twinrig).

Each test writes a deployment config the way a user would (config/real-rig.toml
with the vendor's DBC and signal names), starts the rig and the controller as
two processes on Zenoh (loopback, explicit endpoints), and judges the run by
what the rig itself recorded: its true rod positions and every command frame
with its arrival time, never by the controller's own metrics.

What the product does not do yet is marked ``xfail(strict=True)``: the marker
has to go the moment the feature lands. Two kinds of expectation:

- signals the controller does not map (extra messages, extended ids,
  multiplexed or float signals) must not matter: the loop closes;
- a signal the controller has to fill but cannot (an enable bit, an operating
  mode, a counter of another range, a setpoint in %) must either be filled
  right (the loop closes) or refused at load: exit 2, one line on stderr that
  names the signal, no traceback. Never a run that silently does the wrong thing.
"""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.integration.runtime_helpers import ROOT, free_port, read_until, reaped, twinrig
from tests.integration.vendor_rig import (
    CTRL_STATES,
    SMALL_DEADZONES_V,
    VARIANTS,
    Recorded,
    dbc_text,
    read_record,
)

pytestmark = pytest.mark.timeout(90)

HERE = Path(__file__).resolve().parent
RIG = HERE / "vendor_rig.py"
DBC_DIR = HERE / "vendor_dbc"

# Table 1 of the paper (as config/real-rig.toml); the fake rig's axes are close to it
THETA1 = [-1.118, 0.1751, -0.1332, 0.0761, 4.437e-05, 1.81e-05, 1.099e-06, -6.873e-07]
THETA2 = [-1.003, 0.03041, -0.01021, -0.0172, 5.795e-05, 1.504e-06, -1.342e-05, 3.025e-05]

STEP_M = 0.1  # the step scenario's first level (0 -> 0.1 m at 1 s)
SETTLED_FROM_S = 4.3  # the tracking differentiator brings r to 0.1 m at about 3.8 s
TRACKING_TOL_M = 1e-3
SYNC_TOL_M = 2e-3
PERIOD_S = 0.005
GAP_TOL_S = PERIOD_S + 0.002  # one period and scheduling jitter


def signals(variant: str, **extra: Any) -> dict[str, Any]:
    """The [signals] table a user writes for the vendor DBC: the four roles, the
    alive counter as the command sequence, every twinrig-only role blank (what a
    vendor DBC gets anyway when they are left out; spelled out here so that the
    table reads the same whatever the defaults). ``extras={...}`` is the
    ``[signals.extras]`` table (the other command signals' values)."""
    table = {
        "position_ax1": "POS_AX1.POSITION", "position_ax2": "POS_AX2.POSITION",
        "command_ax1": "VALVE_CMD_AX1.SETPOINT", "command_ax2": "VALVE_CMD_AX2.SETPOINT",
        "command_seq": "ALIVE", "command_tick": "",
        "position_tick_ax1": "", "position_tick_ax2": "",
        "p1_ax1": "", "p2_ax1": "", "p1_ax2": "", "p2_ax2": "",
        "pressure_tick_ax1": "", "pressure_tick_ax2": "",
        "tick": "", "tick_period_us": "",
        "emulator_heartbeat": "", "supervisor_heartbeat": "", "controller_heartbeat": "",
        "status": "", "deadzone_ax1": "", "deadzone_ax2": "",
    }
    table.update(extra)
    return table


def _toml(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):  # an inline table: [signals.extras] as extras = { ... }
        return "{ " + ", ".join(f"{json.dumps(k) if '.' in k else k} = {_toml(v)}"
                                for k, v in value.items()) + " }"
    return repr(value)


def write_config(path: Path, dbc: Path, port: int, out: Path, *, scenario: str = "step",
                 duration_s: float = 5.0, sig: dict[str, Any] | None = None,
                 controller: dict[str, Any] | None = None,
                 timing: dict[str, Any] | None = None) -> Path:
    tables: dict[str, dict[str, Any]] = {
        "bus": {"dbc": str(dbc)},
        "controller": {"transport": f"zenoh:vendor?connect=tcp/127.0.0.1:{port}",
                       "clock": "realtime", "scenario": scenario, "sync": "ladrc",
                       "params": "tuned", "out": str(out), "plant_label": "vendor rig",
                       "duration_s": duration_s, "plots": False,
                       "theta1": THETA1, "theta2": THETA2, **(controller or {})},
        "timing": {"max_sample_age_s": 0.02, "ready_timeout_s": 10.0, **(timing or {})},
        "signals": sig if sig is not None else signals("base"),
    }
    lines = []
    for name, table in tables.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {_toml(v)}" for k, v in table.items()]
        lines.append("")
    path.write_text("\n".join(lines))
    return path


@dataclass
class Run:
    rc: int
    stderr: str
    record: Recorded
    metrics: dict[str, Any] | None

    def refused(self) -> str | None:
        """The one-line load error, if the controller refused the config (checked clean)."""
        if self.rc != 2:
            return None
        lines = self.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in self.stderr, self.stderr
        return lines[0]

    def ran(self) -> None:
        assert self.rc == 0, f"controller exit {self.rc}: {self.stderr[-2000:]}"
        assert "Traceback" not in self.stderr, self.stderr[-2000:]

    def faulted(self, bits: int) -> None:
        """Ended on a latched fault: exit 1, the reason on stderr and in metrics.json."""
        assert self.rc == 1, f"controller exit {self.rc}: {self.stderr[-2000:]}"
        assert "Traceback" not in self.stderr, self.stderr[-2000:]
        assert "fault" in self.stderr.strip().splitlines()[-1], self.stderr[-2000:]
        m = self.metrics
        assert m is not None and m["completed"] is False, m
        assert m["fault_bits"] & bits == bits, m["fault_bits"]
        assert m["stop_reason"].startswith("fault at period"), m["stop_reason"]


def run_pair(tmp_path: Path, variant: str, *, scenario: str = "step", duration_s: float = 5.0,
             sig: dict[str, Any] | None = None, rig_args: tuple[str, ...] = (),
             sigint_after_s: float | None = None, transport: str = "zenoh",
             controller: dict[str, Any] | None = None,
             usr1_after_s: float | None = None, timing: dict[str, Any] | None = None) -> Run:
    """The rig and `twinrig controller --config` against it, both reaped by pid."""
    dbc = tmp_path / f"vendor_{variant}.dbc"
    dbc.write_text(dbc_text(variant))
    port = free_port()
    if transport == "zenoh":
        kwargs = {"interface": "zenoh", "channel": "vendor",
                  "listen": [f"tcp/127.0.0.1:{port}"], "preserve_timestamps": True}
    else:
        kwargs = {"interface": "socketcan", "channel": transport.split(":", 1)[1]}
    rig_out, ctl_out = tmp_path / "rig", tmp_path / "ctl"
    cfg = write_config(tmp_path / "rig.toml", dbc, port, ctl_out, scenario=scenario,
                       duration_s=duration_s, sig=sig, controller=controller, timing=timing)
    if transport != "zenoh":
        text = cfg.read_text().replace(f"zenoh:vendor?connect=tcp/127.0.0.1:{port}", transport)
        cfg.write_text(text)
    with (tmp_path / "rig.err").open("w") as rig_err:
        rig = subprocess.Popen(
            [sys.executable, str(RIG), "--dbc", str(dbc), "--bus-kwargs", json.dumps(kwargs),
             "--out", str(rig_out), "--max-s", str(duration_s + 40), *rig_args],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=rig_err, text=True, start_new_session=True)
    ctl: subprocess.Popen[str] | None = None
    with reaped(rig):
        read_until(rig, "READY vendor_rig", 30)
        ctl = twinrig("controller", "--config", str(cfg))
        with reaped(ctl):
            if sigint_after_s is not None:
                read_until(ctl, "RUN controller", 30)
                time.sleep(sigint_after_s)
                ctl.send_signal(signal.SIGINT)
            if usr1_after_s is not None:  # the operator's reset from the shell
                read_until(ctl, "RUN controller", 30)
                time.sleep(usr1_after_s)
                ctl.send_signal(signal.SIGUSR1)
            rc = ctl.wait(max(duration_s, 5.0) + 10)  # 0: the profile file's own
            assert ctl.stderr is not None
            err = ctl.stderr.read()
        time.sleep(0.1)  # the rig records the silence after the last command
        rig.send_signal(signal.SIGTERM)
        assert rig.wait(20) == 0, (tmp_path / "rig.err").read_text()
    metrics_path = ctl_out / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else None
    return Run(rc, err, read_record(rig_out), metrics)


# --------------------------------------------------------------------------- judging by the rig


def tracking_error_m(run: Run, from_s: float = SETTLED_FROM_S, level_m: float = STEP_M) -> float:
    rec = run.record
    t = rec.since_first_command(rec.ticks["t_s"])
    last = float(rec.since_first_command(rec.commands["t_s"])[-1])
    window = (t >= from_s) & (t <= last)
    assert np.sum(window) > 100, f"the run ended before {from_s} s (last command {last:.2f} s)"
    return float(max(np.max(np.abs(rec.ticks["y1_m"][window] - level_m)),
                     np.max(np.abs(rec.ticks["y2_m"][window] - level_m))))


def assert_loop_closes(run: Run) -> None:
    run.ran()
    err = tracking_error_m(run)
    assert err <= TRACKING_TOL_M, (
        f"tracking error {err * 1e3:.2f} mm after {SETTLED_FROM_S} s (rig's truth); "
        f"rig: {run.record.summary}")


def assert_closes_or_refused(run: Run, names: tuple[str, ...]) -> None:
    """Filled right (the loop closes) or refused at load, naming the signal."""
    line = run.refused()
    if line is not None:
        assert any(n in line for n in names), f"refused without naming {names}: {line}"
        return
    assert_loop_closes(run)


def command_gaps_at_stop(run: Run, last_s: float = 0.2, column: str = "stamp_s") -> float:
    """The longest gap between command frames of an axis in the stream's last
    ``last_s``, by the frames' send stamps (``column="t_s"``: by their arrival at
    the rig, which adds the rig's own scheduling on a loaded host)."""
    worst = 0.0
    for axis in (1, 2):
        t = run.record.command_times(axis, column)
        tail = t[t >= t[-1] - last_s]
        if tail.size > 1:
            worst = max(worst, float(np.max(np.diff(tail))))
    return worst


def last_setpoints(run: Run) -> list[float]:
    c = run.record.commands
    return [float(c["setpoint_v"][c["axis"] == a][-1]) for a in (1, 2)]


# --------------------------------------------------------------------------- the harness


def test_the_rig_imports_nothing_of_twinrig() -> None:
    tree = ast.parse(RIG.read_text())
    allowed = {"can", "cantools", "numpy", "scipy"} | set(sys.stdlib_module_names)
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "no relative imports"
            roots.add((node.module or "").split(".")[0])
    assert roots <= allowed, f"vendor_rig.py imports {sorted(roots - allowed)}"
    assert "__import__" not in RIG.read_text() and "importlib" not in roots


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_dbc_files_are_the_generators(variant: str) -> None:
    assert (DBC_DIR / f"vendor_{variant}.dbc").read_text() == dbc_text(variant), (
        "regenerate: python tests/integration/vendor_rig.py "
        "--write-dbc tests/integration/vendor_dbc")


def test_a_wrong_signal_name_is_refused_in_one_line(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "base", duration_s=1.0,
                   sig=signals("base", position_ax1="POS_AX1.POS_MM"))
    line = run.refused()
    assert line is not None and "POS_MM" in line, run.stderr
    assert run.record.commands["t_s"].size == 0, "nothing was commanded"


# --------------------------------------------------------------------------- what works today


@pytest.mark.parametrize("transport", ["zenoh", "socketcan:vcan0"])
def test_base_metres_and_volts_close_the_loop(tmp_path: Path, transport: str) -> None:
    if transport.startswith("socketcan") and not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 here (modprobe vcan; ip link add vcan0 type vcan)")
    run = run_pair(tmp_path, "base", transport=transport)
    assert_loop_closes(run)
    assert_valves_settle(run)
    s = run.record.summary
    assert s["error_code"] & 1 == 0 and not s["fault_events"], s  # the alive counter counted
    assert run.metrics is not None and run.metrics["completed"]


def test_base_at_a_1ms_position_cycle(tmp_path: Path) -> None:
    assert_loop_closes(run_pair(tmp_path, "base", rig_args=("--cycle-ms", "1")))


def test_a_valve_with_a_small_dead_zone(tmp_path: Path) -> None:
    # the inverse starts from the user's rough estimate (a valve that starts to move
    # at about 1 V), not the paper's +-3.3 V, which over-compensates a 0.6-0.9 V
    # valve into a limit cycle; the adaptive law takes it from there
    small = tuple(str(b) for b in SMALL_DEADZONES_V)
    rough = [1.0, 1.0, 1.0, -1.0]
    run = run_pair(tmp_path, "base", rig_args=("--deadzones", *small),
                   controller={"deadzone_start_ax1": rough, "deadzone_start_ax2": rough})
    assert_loop_closes(run)
    assert_valves_settle(run)
    assert run.metrics is not None
    assert run.metrics["deadzone_start"]["axis1"] == [1.0, 1.0, 1.0, -1.0], run.metrics


def valve_reversals(run: Run, axis: int, from_s: float = SETTLED_FROM_S) -> int:
    """Sign changes of the commands the rig received for ``axis`` from ``from_s`` (|u| > 50 mV)."""
    c = run.record.commands
    t = run.record.since_first_command(c["t_s"])
    u = c["setpoint_v"][(t >= from_s) & (c["axis"] == axis)]
    u = u[np.abs(u) > 0.05]
    return int(np.sum(np.diff(np.sign(u)) != 0))


def assert_valves_settle(run: Run) -> None:
    """At the step's level the valves hold still: at most two reversals per axis."""
    rev = [valve_reversals(run, ax) for ax in (1, 2)]
    assert max(rev) <= 2, f"valve reversals after {SETTLED_FROM_S} s: {rev} (a limit cycle)"


# --------------------------------------------------------------------------- DBC variants


def test_positions_in_mm(tmp_path: Path) -> None:
    assert_loop_closes(run_pair(tmp_path, "mm", sig=signals("mm")))


def test_command_in_percent(tmp_path: Path) -> None:
    assert_closes_or_refused(run_pair(tmp_path, "percent"), ("SETPOINT", "%"))


def test_big_endian_signals(tmp_path: Path) -> None:
    assert_loop_closes(run_pair(tmp_path, "big_endian"))


def test_enable_bit(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "enable", sig=signals("enable", extras={"ENABLE": "enable"}))
    assert_closes_or_refused(run, ("ENABLE",))
    c = run.record.commands
    assert np.any(c["enable"] == 1), "the enable bit was never set"
    assert c["enable"][0] == 1 and c["enable"][1] == 1, "period 0's commands did not enable"
    moving = np.abs(c["setpoint_v"]) > 0.0
    assert np.all(c["enable"][moving] == 1), "a non-zero setpoint went out disabled"
    assert c["enable"][-1] == 0, "the last command (0 V, stopped) still enabled the valve"


def test_an_undeclared_enable_bit_is_refused(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "enable", duration_s=1.0)
    line = run.refused()
    assert line is not None and "ENABLE" in line, run.stderr
    assert run.record.commands["t_s"].size == 0, "nothing was commanded"


def test_four_bit_alive_counter(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "counter4")
    assert_closes_or_refused(run, ("ALIVE",))
    if run.rc == 0:
        assert not run.record.summary["fault_events"], run.record.summary


def test_opmode_must_be_set(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "opmode", sig=signals("opmode", extras={"OPMODE": "SETPOINT"}))
    assert_closes_or_refused(run, ("OPMODE",))


def test_unmapped_extended_multiplexed_and_float_messages_do_not_matter(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "extras")
    line = run.refused()
    assert line is None, f"refused at load: {line}"
    assert_loop_closes(run)


RIG_HB = {"message": "VENDOR_HB", "state": "NMT_STATE", "ok": ["OPERATIONAL"]}
"""The vendor rig's heartbeat in its own layout (a CiA 301-like NMT state). Its
ERROR_CODE is not mapped as the fault: it also carries the rig's command-watchdog
warning (a command more than 15 ms late on a loaded host), which the rig clears by
itself; the NMT state says whether it may be driven (the unit tests map a fault
signal too)."""


def test_a_rig_heartbeat_in_twinrig_layout_is_refused_with_the_way_out(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "base", duration_s=1.0,
                   sig=signals("base", emulator_heartbeat="VENDOR_HB"))
    line = run.refused()
    assert line is not None and "VENDOR_HB" in line and "rig's layout" in line, run.stderr


CTRL_HB = {"message": "CTRL_HB", "state": "STATE", "fault": "FAULT", "alive": "CNT",
           "states": {"INIT": "BOOTING", "READY": "STANDBY", "RUNNING": "ACTIVE",
                      "STOPPING": "HALTED", "STOPPED": "HALTED", "FAULT": "ERROR"}}
"""The controller's heartbeat as the "status" rig wants it (its names for the states)."""
CTRL_HB_EXTRAS = {"CTRL_HB.NODE": 5, "CTRL_HB.CHK": "checksum:xor8"}
STATE_CODE = {name: code for code, name in CTRL_STATES.items()}


def status_signals(**extra: Any) -> dict[str, Any]:
    return signals("status", controller_heartbeat=CTRL_HB, extras=CTRL_HB_EXTRAS, **extra)


def test_controller_heartbeat_in_the_rigs_layout(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "status", duration_s=2.0, sig=status_signals())
    run.ran()
    hb = run.record.controller_hb
    assert hb["t_s"].size >= 15, f"{hb['t_s'].size} CTRL_HB frames in a 2 s run"
    assert np.all(hb["checksum_ok"] == 1), "a CTRL_HB's XOR checksum is wrong"
    assert np.all(hb["node"] == 5) and np.all(hb["fault"] == 0)
    states = hb["state"].astype(int)
    # the sequence as the rig reads it: booting, active, halted (repeats collapsed)
    seq = [CTRL_STATES[int(v)] for i, v in enumerate(states) if i == 0 or v != states[i - 1]]
    assert seq == ["BOOTING", "ACTIVE", "HALTED"], seq
    assert np.all(np.diff(hb["cnt"].astype(int)) % 16 == 1), "the 4-bit counter skipped"
    active = hb["t_s"][states == STATE_CODE["ACTIVE"]]
    assert float(np.max(np.diff(active))) <= 0.15, "ACTIVE heartbeats more than 150 ms apart"


def test_a_state_the_rig_has_no_name_for_is_refused(tmp_path: Path) -> None:
    partial = {**CTRL_HB, "states": {"RUNNING": "ACTIVE"}}
    run = run_pair(tmp_path, "status", duration_s=1.0,
                   sig=signals("status", controller_heartbeat=partial, extras=CTRL_HB_EXTRAS))
    line = run.refused()
    assert line is not None and "CTRL_HB.STATE has no value for the controller's INIT" in line, (
        run.stderr)


def test_rig_heartbeat_fault_stops_the_controller(tmp_path: Path) -> None:
    trip_s = 1.5
    run = run_pair(tmp_path, "status", duration_s=3.0,
                   sig=status_signals(emulator_heartbeat=RIG_HB),
                   rig_args=("--hpu-trip-at-s", str(trip_s)))
    assert run.rc == 1 and run.metrics is not None and run.metrics["fault_bits"] != 0, (
        "the rig reported a fault in its heartbeat; the controller did not")
    run.faulted(512)  # FAULT_RIG
    detail = " ".join(run.metrics["fault"].get("detail", []))
    assert "NMT_STATE = STOPPED" in detail, run.metrics["fault"]
    hb = run.record.controller_hb  # and the rig hears it: ERROR with the fault bits
    t = run.record.since_first_command(hb["t_s"])
    err = (hb["state"] == STATE_CODE["ERROR"]) & (hb["fault"].astype(int) & 512 != 0)
    assert np.any(err), "no CTRL_HB said ERROR with FAULT_RIG"
    assert float(np.min(t[err])) < trip_s + 0.25, "the ERROR heartbeat came late"
    c = run.record.commands
    after = run.record.since_first_command(c["t_s"]) > trip_s + 0.25
    assert np.all(np.abs(c["setpoint_v"][after]) < 1e-3), "it kept driving a faulted rig"


# ------------------------------------------------------------------------ safety on a foreign rig


def test_approach_keeps_the_axes_together(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "base", scenario="sine", duration_s=3.0,
                   rig_args=("--start-mm", "10", "10"))
    run.ran()
    rec = run.record
    t = rec.since_first_command(rec.ticks["t_s"])
    during = (t >= 0.0) & (t <= rec.since_first_command(rec.commands["t_s"])[-1])
    sync = np.abs(rec.ticks["y1_m"][during] - rec.ticks["y2_m"][during])
    assert float(np.max(sync)) <= SYNC_TOL_M, f"sync error up to {np.max(sync) * 1e3:.1f} mm"


def test_a_dead_valve_is_a_following_error_fault(tmp_path: Path) -> None:
    # axis 2's valve passes nothing (break-points beyond +-10 V): its rod stays at 0
    # while the step's reference rises; the sync limit out of the way (the sync law
    # holds axis 1 back, so the sync error grows slower than the following error)
    run = run_pair(tmp_path, "base", duration_s=5.0,
                   rig_args=("--deadzones", "2.6", "-3.1", "99", "-99"),
                   controller={"sync_error_max_m": 0.15, "following_error_max_m": 0.01})
    run.faulted(64)  # FAULT_FOLLOWING_AX2
    assert run.metrics is not None and "axis 2 following error" in " ".join(
        run.metrics["fault"]["what"]), run.metrics["fault"]
    c = run.record.commands
    t = run.record.since_first_command(c["t_s"])
    k = run.metrics["fault"]["period"]
    after = t > k * PERIOD_S + 0.05
    assert np.any(after), "the controller stopped commanding at the fault"
    assert np.all(np.abs(c["setpoint_v"][after]) < 1e-3), "it drove on after the fault"
    y2 = run.record.ticks["y2_m"]
    assert float(np.max(np.abs(y2))) < 1e-3, "the dead axis moved: not the test's rig"


def test_sigint_in_the_ready_wait_acts_at_once(tmp_path: Path) -> None:
    # nobody on the bus: the controller waits for the rig's samples (10 s timeout)
    dbc = tmp_path / "vendor_base.dbc"
    dbc.write_text(dbc_text("base"))
    cfg = write_config(tmp_path / "rig.toml", dbc, free_port(), tmp_path / "ctl")
    ctl = twinrig("controller", "--config", str(cfg))
    with reaped(ctl):
        read_until(ctl, "controller: realtime loop", 30, stream="stderr")
        time.sleep(1.0)  # well inside the wait
        sent = time.monotonic()
        ctl.send_signal(signal.SIGINT)
        read_until(ctl, "controller: stopped before the run started", 10, stream="stderr")
        took = time.monotonic() - sent
        rc = ctl.wait(10)
        exited = time.monotonic() - sent
        assert ctl.stderr is not None
        err = ctl.stderr.read()
    print(f"SIGINT in the ready wait: acted after {took * 1e3:.0f} ms, exited after "
          f"{exited * 1e3:.0f} ms")
    assert took <= 0.2, f"the controller took {took * 1e3:.0f} ms to act on SIGINT"
    assert exited <= 2.0, f"the controller took {exited:.2f} s to exit after SIGINT"
    assert rc == 130 and "Traceback" not in err, (rc, err)
    m = json.loads((tmp_path / "ctl" / "metrics.json").read_text())
    assert m["completed"] is False and "before the run" in m["stop_reason"], m


def test_stale_samples_latch_a_fault(tmp_path: Path) -> None:
    at, span = 1.5, 0.3
    run = run_pair(tmp_path, "base", duration_s=3.0,
                   rig_args=("--silence-at-s", str(at), "--silence-for-s", str(span)))
    run.faulted(1)
    assert "FAULT" in run.stderr, run.stderr
    c = run.record.commands
    after = run.record.since_first_command(c["t_s"]) > at + span + 0.02
    assert np.any(after), "the controller stopped commanding"
    worst = float(np.max(np.abs(c["setpoint_v"][after])))
    assert worst < 1e-3, f"after the silence the valves were driven again ({worst:.2f} V)"


def _driven(run: Run, t0: float, t1: float) -> float:
    """The largest |setpoint| the rig received between t0 and t1 after the first command."""
    c = run.record.commands
    t = run.record.since_first_command(c["t_s"])
    window = (t >= t0) & (t <= t1)
    assert np.any(window), f"no command between {t0} and {t1} s"
    return float(np.max(np.abs(c["setpoint_v"][window])))


def test_a_reset_from_the_rig_resumes_the_profile(tmp_path: Path) -> None:
    # samples silent 0.5-0.8 s: FAULT_STALE (latched, the profile's time stops at
    # ~0.6 s); samples back, nothing moves; RESET on the rig's panel at 1.5 s:
    # the profile goes on from where it stopped, its step (at 1.0 s of profile
    # time) comes 0.9 s late (the rod crosses 50 mm at ~2.4 s without a fault,
    # the tracking differentiator's rise), and settles
    run = run_pair(tmp_path, "status", duration_s=6.0,
                   sig=status_signals(reset="RIG_CMD.RESET"),
                   rig_args=("--silence-at-s", "0.5", "--silence-for-s", "0.3",
                             "--reset-at-s", "1.5"))
    assert run.rc == 1, f"a run with a fault must not exit 0, reset or not: {run.stderr}"
    assert "reset" in run.stderr.strip().splitlines()[-1], run.stderr[-1000:]
    m = run.metrics
    assert m is not None and m["completed"] is True and m["fault_bits"] == 0, m
    assert m["faults_seen_bits"] & 1 and len(m["resets"]) == 1, m
    reset = m["resets"][0]
    assert "samples stale" in reset["what"] and "RIG_CMD.RESET" in reset["source"], reset
    worst = _driven(run, 0.85, 1.45)
    assert worst < 1e-3, f"driven at {worst:.2f} V with the fault latched, before the reset"
    rec = run.record
    t = rec.since_first_command(rec.ticks["t_s"])
    y1 = rec.ticks["y1_m"]
    assert float(np.max(np.abs(y1[t <= 1.5]))) < 2e-3, "the rod moved before the reset"
    crossed = float(t[np.argmax(y1 > STEP_M / 2)])
    assert 2.9 < crossed < 3.8, f"the step came at {crossed:.2f} s, not ~0.9 s late"
    last = float(rec.since_first_command(rec.commands["t_s"])[-1])
    assert tracking_error_m(run, from_s=last - 1.2) <= TRACKING_TOL_M
    hb = rec.controller_hb  # the rig heard ERROR (bit 1), then ACTIVE again
    states = [CTRL_STATES[int(v)] for v in hb["state"]]
    first_error = states.index("ERROR")
    assert hb["fault"][first_error] == 1 and "ACTIVE" in states[first_error:], states


def test_a_reset_is_refused_while_the_cause_lasts(tmp_path: Path) -> None:
    # samples silent 0.5-2.0 s: RESET pressed at 1.0 s is refused (still stale);
    # SIGUSR1 at 2.6 s, the samples back: accepted
    run = run_pair(tmp_path, "status", duration_s=3.0,
                   sig=status_signals(reset="RIG_CMD.RESET"),
                   rig_args=("--silence-at-s", "0.5", "--silence-for-s", "1.5",
                             "--reset-at-s", "1.0"),
                   usr1_after_s=2.6)
    assert "refused" in run.stderr and "position samples stale" in run.stderr, run.stderr
    m = run.metrics
    assert m is not None and len(m["resets"]) == 1, m
    assert m["resets"][0]["source"] == "SIGUSR1", m["resets"]
    assert _driven(run, 2.05, 2.5) < 1e-3, "driven after the samples came back, before a reset"
    assert run.rc == 1


def test_no_command_gap_at_the_normal_end(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "base", duration_s=2.0)
    run.ran()
    assert last_setpoints(run) == [0.0, 0.0]
    gap = command_gaps_at_stop(run)
    assert gap <= GAP_TOL_S, (f"{gap * 1e3:.1f} ms between commands at the stop (sent; "
                              f"{command_gaps_at_stop(run, column='t_s') * 1e3:.1f} ms "
                              f"as they arrived)")


def test_no_command_gap_at_sigint(tmp_path: Path) -> None:
    run = run_pair(tmp_path, "base", duration_s=10.0, sigint_after_s=1.5)
    run.ran()
    assert last_setpoints(run) == [0.0, 0.0]
    gap = command_gaps_at_stop(run)
    assert gap <= GAP_TOL_S, (f"{gap * 1e3:.1f} ms between commands at the stop (sent; "
                              f"{command_gaps_at_stop(run, column='t_s') * 1e3:.1f} ms "
                              f"as they arrived)")


def test_the_rig_runs_stand_alone() -> None:
    # a user's program: runs from its own folder, without the repository on the path
    out = subprocess.run([sys.executable, str(RIG), "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60, env={**os.environ, "PYTHONPATH": ""})
    assert out.returncode == 0 and "--bus-kwargs" in out.stdout, out.stderr


# --------------------------------------------------------------------------- the reference


REFERENCE_ROLES = {"reference_ax1": "REF_POS.REF_AX1", "reference_ax2": "REF_POS.REF_AX2"}


def held_level_error_m(run: Run, from_s: float, levels_m: tuple[float, float]) -> float:
    """The largest |y_i - level_i| of the rig's true positions from ``from_s`` (after
    the first command) to the last command."""
    rec = run.record
    t = rec.since_first_command(rec.ticks["t_s"])
    last = float(rec.since_first_command(rec.commands["t_s"])[-1])
    window = (t >= from_s) & (t <= last)
    assert np.sum(window) > 100, f"the run ended before {from_s} s (last command {last:.2f} s)"
    return float(max(np.max(np.abs(rec.ticks["y1_m"][window] - levels_m[0])),
                     np.max(np.abs(rec.ticks["y2_m"][window] - levels_m[1]))))


def test_a_reference_per_axis_from_the_bus_in_mm(tmp_path: Path) -> None:
    # the rig sends REF_POS (its own DBC signals, in mm): the axes part to 80 / 70 mm
    ref = tmp_path / "ref.csv"
    ref.write_text("t [s], r1 [mm], r2 [mm]\n0, 50, 50\n0.5, 50, 50\n1.5, 80, 70\n4, 80, 70\n")
    run = run_pair(tmp_path, "reference", scenario="bus", duration_s=4.0,
                   sig=signals("reference", **REFERENCE_ROLES), controller={"plots": True},
                   rig_args=("--reference-csv", str(ref), "--start-mm", "50", "50"))
    run.ran()
    err = held_level_error_m(run, 3.0, (0.080, 0.070))
    print(f"bus reference per axis: {err * 1e3:.3f} mm from 80 / 70 mm after 3 s (rig's truth)")
    assert err <= TRACKING_TOL_M, f"{err * 1e3:.2f} mm off the bus reference's levels"
    m = run.metrics
    assert m is not None and m["scenario"] == "bus" and m["per_axis_reference"] is True, m
    assert m["td"] is True, m  # the tracking differentiator smooths what the bus sends
    assert m["completed"] and m["fault_bits"] == 0, m
    png = tmp_path / "ctl" / "run.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_a_stale_bus_reference_holds_then_latches_its_fault(tmp_path: Path) -> None:
    stop_s = 1.5
    ref = tmp_path / "ref.csv"
    ref.write_text("t [s], r [mm]\n0, 50\n0.5, 50\n1.2, 60\n4, 60\n")
    run = run_pair(tmp_path, "reference", duration_s=3.0, scenario="bus",
                   sig=signals("reference", reference="REF_POS.REF_AX1"),
                   rig_args=("--reference-csv", str(ref), "--start-mm", "50", "50",
                             "--reference-stop-at-s", str(stop_s)))
    run.faulted(256)  # FAULT_REFERENCE_STALE
    assert run.metrics is not None and "reference stale" in run.metrics["fault"]["names"]
    k = run.metrics["fault"]["period"]
    # after the last frame: max_sample_age_s (20 ms), then 20 stale periods (100 ms)
    print(f"reference silent at {stop_s} s: FAULT at period {k} ({k * PERIOD_S:.3f} s)")
    assert stop_s + 0.1 <= k * PERIOD_S <= stop_s + 0.3, k
    trace = np.genfromtxt(tmp_path / "ctl" / "trace.csv", delimiter=",", names=True)
    held = trace["r_m"][int(stop_s / PERIOD_S) + 10:k]
    assert held.size > 10 and np.all(np.abs(held - 0.060) < 1e-4), "the last value held"
    c = run.record.commands
    after = run.record.since_first_command(c["t_s"]) > k * PERIOD_S + 0.05
    assert np.any(after), "the controller stopped commanding"
    assert np.all(np.abs(c["setpoint_v"][after]) < 1e-3), "it drove on after the fault"


def test_a_profile_file_runs_on_the_rig(tmp_path: Path) -> None:
    prof = tmp_path / "profile.csv"
    prof.write_text("# a step and a ramp\nt [ms], r [mm]\n0, 50\n500, 50\n501, 70\n"
                    "2000, 70\n2500, 60\n3500, 60\n")
    run = run_pair(tmp_path, "base", scenario="file", duration_s=0.0,
                   controller={"profile": str(prof), "plots": True},
                   rig_args=("--start-mm", "50", "50"))
    run.ran()
    err = held_level_error_m(run, 3.1, (0.060, 0.060))
    print(f"profile file on the rig: {err * 1e3:.3f} mm from 60 mm after 3.1 s (rig's truth)")
    assert err <= TRACKING_TOL_M
    m = run.metrics
    assert m is not None and m["scenario"] == "file", m
    assert m["approach"]["periods"] == 0 and m["timing"]["ticks"] == 700, m  # the file's 3.5 s
    assert (tmp_path / "ctl" / "run.png").stat().st_size > 20_000


@pytest.mark.parametrize(("profile", "controller", "words"), [
    ("t, r\n0, 0.05\n1, 0.25\n", {}, ("profile.csv:3", "r = 250 mm", "outside")),
    ("t, r\n0, 0.05\n1, 0.06\n", {"approach_speed_m_s": 0.3}, ("approach_speed_m_s",
                                                               "top speed")),
])
def test_a_profile_the_run_would_trip_on_is_refused_before_it(
        tmp_path: Path, profile: str, controller: dict[str, Any],
        words: tuple[str, ...]) -> None:
    prof = tmp_path / "profile.csv"
    prof.write_text(profile)
    run = run_pair(tmp_path, "base", scenario="file", duration_s=0.0,
                   controller={"profile": str(prof), **controller})
    line = run.refused()
    assert line is not None and all(w in line for w in words), run.stderr
    assert run.record.commands["t_s"].size == 0, "nothing was commanded"
