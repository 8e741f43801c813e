"""The SocketCAN suite in User-Mode Linux guests, for kernels without CAN.

``test_socketcan_guest.py`` runs with pytest inside guests booted by
``tests/uml/guest.py`` (over vcan0/vcan1 of the guest kernel); each test
here asserts the guest's verdict for one test there, with the guest's own
report on failure. The CAN-tools tests share one guest; each runtime test
(three processes on one guest CPU, tens of seconds) gets a guest of its own,
and the guests run two at a time (this machine has two cores), together
with the harness's own checks: a failing command, a failing init and a hung
guest all fail loudly and leave no process behind.

Where vcan is native the guest file runs directly and the suite here skips;
where neither vcan nor ``linux.uml`` exists both skip, saying how to enable
them. ``TWINRIG_SOCKETCAN_*`` variables are passed into the guests.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # the harness lives in tests/uml (not installed)
    sys.path.insert(0, str(ROOT))

from tests.uml.guest import (  # noqa: E402
    GuestError,
    GuestResult,
    cache_snapshot,
    numba_cache_dir,
    run_in_guest,
    unavailable_reason,
    warm_numba_cache,
)
from tests.uml.vcan import where  # noqa: E402

GUEST_FILE = Path(__file__).with_name("test_socketcan_guest.py")
GUEST_TIMEOUT_S = 300.0
PARALLEL_GUESTS = 2

pytestmark = pytest.mark.timeout(2 * GUEST_TIMEOUT_S + 60)


def guest_groups() -> dict[str, list[str]]:
    """Guest runs and the guest tests each one runs (known without booting):
    every test that takes the ``runtime`` fixture alone, the rest together."""
    groups: dict[str, list[str]] = {"tools": []}
    for node in ast.parse(GUEST_FILE.read_text()).body:
        if isinstance(node, ast.FunctionDef) and node.name.startswith("test_"):
            if "runtime" in {a.arg for a in node.args.args}:
                groups[node.name] = [node.name]
            else:
                groups["tools"].append(node.name)
    return groups


GROUPS = guest_groups()
GROUP_OF = {name: group for group, names in GROUPS.items() for name in names}
RUNTIME_GROUPS = set(GROUPS) - {"tools"}


def runtime_missing() -> str | None:
    """Why the runtime tests would skip in the guest, checked on the host."""
    probe = subprocess.run(
        [sys.executable, "-m", "twinrig.cli", "experiment", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    if probe.returncode != 0 or "--transport" not in probe.stdout:
        return "`twinrig experiment` is not available (twinrig/orchestration not there yet)"
    return None


@dataclass(frozen=True)
class Case:
    outcome: str  # passed, failed, error, skipped
    message: str
    details: str


@dataclass(frozen=True)
class GuestSuite:
    result: GuestResult
    cases: dict[str, list[Case]]  # test function name -> its cases (parametrised: several)
    measurements: dict[str, dict[str, object]]


def parse_junit(path: Path) -> dict[str, list[Case]]:
    cases: dict[str, list[Case]] = {}
    for tc in ET.parse(path).getroot().iter("testcase"):
        name = tc.get("name", "").split("[", 1)[0]
        outcome, message, details = "passed", "", ""
        for tag in ("failure", "error", "skipped"):
            node = tc.find(tag)
            if node is not None:
                outcome = "failed" if tag == "failure" else tag
                message, details = node.get("message", ""), node.text or ""
                break
        cases.setdefault(name, []).append(Case(outcome, message, details))
    return cases


def run_group(group: str, run_dir: Path) -> GuestSuite:
    """One guest running pytest on some tests of the guest file."""
    junit = run_dir / "junit.xml"
    numba = numba_cache_dir()  # filled on the host before the first guest starts
    env = {k: v for k, v in os.environ.items() if k.startswith("TWINRIG_SOCKETCAN_")}
    rel = GUEST_FILE.relative_to(ROOT)
    result = run_in_guest(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-rA",
            "-p",
            "no:cacheprovider",
            "-p",
            "no:hypothesispytest",
            f"--junitxml={junit}",
            *[f"{rel}::{name}" for name in GROUPS[group]],
        ],
        run_dir=run_dir,
        env={"NUMBA_CACHE_DIR": str(numba), **env},
        writable=[numba],
        timeout_s=GUEST_TIMEOUT_S,
    )
    if not junit.exists():  # boot, module or pytest start-up failure
        raise GuestError(f"the guest for {group!r} produced no test report\n{result.describe()}")
    measurements = {
        p.stem: json.loads(p.read_text()) for p in sorted(run_dir.glob("measurements/*.json"))
    }
    return GuestSuite(result, parse_junit(junit), measurements)


# The harness's own checks, each one guest run.
def _failing_command(run_dir: Path) -> GuestResult:
    return run_in_guest(["sh", "-c", "echo from-inside >&2; exit 7"], run_dir=run_dir)


def _failing_init(run_dir: Path) -> GuestResult:
    # an interface name longer than IFNAMSIZ: the guest's `ip link add` fails
    return run_in_guest(["true"], run_dir=run_dir, ifaces=("vcan_name_far_too_long",))


def _hung_guest(run_dir: Path) -> GuestResult:
    return run_in_guest(["sleep", "600"], run_dir=run_dir, timeout_s=6)


HARNESS: dict[str, Callable[[Path], GuestResult]] = {
    "failing_command": _failing_command,
    "failing_init": _failing_init,
    "hung_guest": _hung_guest,
}


#: Rough guest wall times measured here, only to start the longest first.
EXPECTED_S = {
    "test_lockstep_experiment_over_vcan_equals_simulate": 60.0,
    "test_killed_controller_leaves_the_valves_centred": 30.0,
    "test_realtime_experiment_over_vcan_reports_its_timing": 27.0,
    "test_recorded_commands_replayed_by_canplayer_drive_the_emulator": 45.0,
    "test_cangen_noise_does_not_disturb_a_running_rig": 60.0,
    "test_supervisor_sequence_and_heartbeat_loss_over_vcan": 95.0,
    "tools": 20.0,
    "hung_guest": 6.0,
    "failing_command": 3.0,
    "failing_init": 3.0,
}


class Guests:
    """Every guest run this session's selected tests need, started together
    (longest first) on :data:`PARALLEL_GUESTS` workers."""

    def __init__(self, jobs: list[str], folder: Path) -> None:
        self._pool = ThreadPoolExecutor(PARALLEL_GUESTS, thread_name_prefix="uml-guest")
        self._futures: dict[str, Future[object]] = {}
        self._skipped: dict[str, str] = {}
        suite_ok = where()[0] == "uml"
        no_runtime = runtime_missing() if suite_ok and set(jobs) & RUNTIME_GROUPS else None
        #: The guests' numba cache, compiled here on the host first (a cold
        #: compile inside a loaded guest outlasts the controller's ready wait),
        #: and what it held before the guests ran: they should only read it.
        self.numba_warm_s: float | None = None
        self.numba_before: dict[str, tuple[int, int]] | None = None
        if suite_ok and set(jobs) - set(HARNESS):
            self.numba_warm_s = warm_numba_cache(numba_cache_dir())
            self.numba_before = cache_snapshot(numba_cache_dir())
        for job in sorted(jobs, key=lambda j: -EXPECTED_S.get(j, 30.0)):
            run_dir = folder / job
            run_dir.mkdir()
            if job in HARNESS:
                self._futures[job] = self._pool.submit(HARNESS[job], run_dir)
            elif job in RUNTIME_GROUPS and no_runtime:
                self._skipped[job] = no_runtime  # no guest boot for a test that would skip
            elif suite_ok:
                self._futures[job] = self._pool.submit(run_group, job, run_dir)

    def started(self) -> list[str]:
        return list(self._futures)

    def get(self, job: str) -> object:
        if job in self._skipped:
            pytest.skip(self._skipped[job])
        return self._futures[job].result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _job_of(item: pytest.Item) -> str | None:
    if item.module is not sys.modules[__name__]:  # type: ignore[attr-defined]
        return None
    callspec = getattr(item, "callspec", None)
    if callspec is not None and "name" in callspec.params:
        return GROUP_OF[callspec.params["name"]]
    if item.name == "test_guest_runs_are_clean":
        return None  # uses whatever ran
    return HARNESS_TESTS.get(item.name)


@pytest.fixture(scope="session")
def guests(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Guests]:
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    jobs = {job for item in request.session.items if (job := _job_of(item)) is not None}
    pool = Guests(sorted(jobs), tmp_path_factory.mktemp("uml"))
    try:
        yield pool
    finally:
        pool.close()


@pytest.fixture
def suite_mode() -> None:
    mode, detail = where()
    if mode == "native":
        pytest.skip(f"{detail}: test_socketcan_guest.py runs natively, no guest needed")
    if mode == "skip":
        pytest.skip(detail)


@pytest.mark.parametrize("name", list(GROUP_OF))
def test_in_guest(suite_mode: None, guests: Guests, name: str) -> None:
    suite = guests.get(GROUP_OF[name])
    assert isinstance(suite, GuestSuite)
    cases = suite.cases.get(name)
    if not cases:
        raise GuestError(f"{name} did not run in the guest\n" + suite.result.describe())
    bad = [c for c in cases if c.outcome in ("failed", "error")]
    if bad:
        raise GuestError(
            f"{name} {bad[0].outcome} in the guest: {bad[0].message}\n{bad[0].details}\n"
            + suite.result.describe()
        )
    if all(c.outcome == "skipped" for c in cases):
        pytest.skip(f"skipped in the guest: {cases[0].message}")


def test_guest_runs_are_clean(
    suite_mode: None, guests: Guests, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each guest exited 0, powered off by itself, left nothing running; report timing."""
    lines = []
    for group in GROUPS:
        if group not in guests.started():
            continue  # not selected in this session, or skipped without a guest
        suite = guests.get(group)
        assert isinstance(suite, GuestSuite)
        r = suite.result.check()
        assert r.stage == "done" and not r.timed_out
        assert "Power down" in r.console or "Power Off" in r.console
        lines.append(
            f"UML guest {group}: boot {r.boot_s:.1f} s, guest pytest {r.command_s:.1f} s, "
            f"wall {r.wall_s:.1f} s"
        )
        lines += [f"  {name}: {json.dumps(values)}" for name, values in suite.measurements.items()]
    if guests.numba_before is not None:
        lines.append(f"numba kernels compiled on the host in {guests.numba_warm_s:.1f} s")
        after = cache_snapshot(numba_cache_dir())
        changed = sorted(k for k in after if guests.numba_before.get(k) != after[k])
        assert not changed, (
            "the guests compiled numba kernels the host's warm-up did not (a cold compile "
            f"in a guest can outlast a ready wait): {changed}"
        )
    with capsys.disabled():
        print("\n" + "\n".join(lines))


# ------------------------------------------------------------------ the harness itself


def test_failing_command_fails_with_its_output(guests: Guests) -> None:
    result = guests.get("failing_command")
    assert isinstance(result, GuestResult)
    assert result.exit_code == 7 and result.stage == "done"
    assert "from-inside" in result.output
    with pytest.raises(GuestError) as caught:
        result.check()
    assert "exit code: 7" in str(caught.value) and "from-inside" in str(caught.value)
    assert not result.leftover_pids


def test_failing_init_is_reported_not_passed(guests: Guests) -> None:
    result = guests.get("failing_init")
    assert isinstance(result, GuestResult)
    assert result.exit_code is None and result.stage == "vcan"
    assert "ip link add vcan_name_far_too_long" in result.failure
    with pytest.raises(GuestError) as caught:
        result.check()
    assert "stage reached: vcan" in str(caught.value)
    assert "ip link add" in str(caught.value), "the guest's own output is shown"
    assert not result.leftover_pids


def test_hung_guest_is_killed_with_all_its_processes(guests: Guests) -> None:
    result = guests.get("hung_guest")
    assert isinstance(result, GuestResult)
    assert result.timed_out and result.exit_code is None
    assert not result.leftover_pids, "the whole process group is gone"
    with pytest.raises(GuestError, match="timed out: True"):
        result.check()


HARNESS_TESTS = {
    "test_failing_command_fails_with_its_output": "failing_command",
    "test_failing_init_is_reported_not_passed": "failing_init",
    "test_hung_guest_is_killed_with_all_its_processes": "hung_guest",
}
