"""The delay and jitter cases of ``test_network_hosts.py`` in a User-Mode Linux
guest, for kernels without ``sch_netem`` (this machine's).

The guest's kernel ships ``veth`` and ``sch_netem`` as modules
(``tests/uml/guest.py`` loads them): one guest runs pytest on the netem tests
of ``test_network_hosts.py`` (namespaces, veth links, ``tc netem``, the
router, the emulator and the controller each in its namespace, as root in the
guest), and each test here asserts the guest's verdict for one of them, with
the guest's own report on failure. One guest boot for all of them.

Where this kernel has netem, those tests run natively and this file skips;
where neither netem nor ``linux.uml`` exists, both skip with the reason.
Realtime inside: run under ``flock /tmp/twinrig-rt.lock``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # the harness lives in tests/uml (not installed)
    sys.path.insert(0, str(ROOT))

from tests.integration.netns import netem_unavailable, unavailable  # noqa: E402
from tests.integration.test_socketcan_uml import Case, parse_junit  # noqa: E402
from tests.uml.guest import (  # noqa: E402
    NETEM_MODULES,
    GuestError,
    GuestResult,
    netem_unavailable_reason,
    numba_cache_dir,
    run_in_guest,
    warm_numba_cache,
)

HOSTS_FILE = Path(__file__).with_name("test_network_hosts.py")
#: The tests of ``test_network_hosts.py`` that need netem.
NETEM_TESTS = ("test_netem_delay_on_every_link",)
GUEST_TIMEOUT_S = 400.0

pytestmark = pytest.mark.timeout(GUEST_TIMEOUT_S + 60)


def where() -> tuple[str, str]:
    """``("native" | "uml" | "skip", why)``: where the netem cases run from here."""
    native = unavailable()
    if native is None:
        native = netem_unavailable()
    if native is None:
        return "native", "this kernel has netem: test_network_hosts.py runs them, no guest"
    guest = netem_unavailable_reason()
    if guest is None:
        return "uml", f"{native}; using a User-Mode Linux guest"
    return "skip", f"the netem cases need sch_netem: {native}; and no guest: {guest}"


class GuestRun:
    def __init__(self, result: GuestResult, cases: dict[str, list[Case]],
                 measurements: dict[str, dict[str, object]]) -> None:
        self.result, self.cases, self.measurements = result, cases, measurements


@pytest.fixture(scope="module")
def guest(tmp_path_factory: pytest.TempPathFactory) -> GuestRun:
    mode, why = where()
    if mode != "uml":
        pytest.skip(why)
    run_dir = tmp_path_factory.mktemp("uml-netem")
    numba = numba_cache_dir()
    warm_numba_cache(numba)  # a cold compile in the guest outlasts a ready wait
    junit = run_dir / "junit.xml"
    rel = HOSTS_FILE.relative_to(ROOT)
    result = run_in_guest(
        [sys.executable, "-m", "pytest", "-q", "-rA", "-s", "-p", "no:cacheprovider",
         "-p", "no:hypothesispytest", f"--junitxml={junit}",
         *[f"{rel}::{name}" for name in NETEM_TESTS]],
        run_dir=run_dir,
        env={"NUMBA_CACHE_DIR": str(numba)},
        writable=[numba],
        modules=NETEM_MODULES,
        timeout_s=GUEST_TIMEOUT_S,
    )
    if not junit.exists():
        raise GuestError(f"the netem guest produced no test report\n{result.describe()}")
    measurements = {p.stem: json.loads(p.read_text())
                    for p in sorted(run_dir.glob("measurements/*.json"))}
    return GuestRun(result, parse_junit(junit), measurements)


@pytest.mark.parametrize("name", NETEM_TESTS)
def test_in_guest(guest: GuestRun, name: str) -> None:
    cases = guest.cases.get(name)
    if not cases:
        raise GuestError(f"{name} did not run in the guest\n" + guest.result.describe())
    bad = [c for c in cases if c.outcome in ("failed", "error")]
    if bad:
        raise GuestError(f"{name} {bad[0].outcome} in the guest: {bad[0].message}\n"
                         f"{bad[0].details}\n" + guest.result.describe())
    skipped = [c for c in cases if c.outcome == "skipped"]
    assert not skipped, f"skipped in a guest that has netem: {skipped[0].message}"


def test_guest_run_is_clean(guest: GuestRun, capsys: pytest.CaptureFixture[str]) -> None:
    """The guest exited 0, powered off by itself, left nothing running; its
    measurements (round trip, lateness per case) are printed."""
    r = guest.result.check()
    assert r.stage == "done" and not r.timed_out
    lines = [f"UML netem guest: boot {r.boot_s:.1f} s, guest pytest {r.command_s:.1f} s"]
    lines += [f"  {name}: {json.dumps(v)}" for name, v in guest.measurements.items()]
    assert guest.measurements, "the guest's tests reported no measurement"
    with capsys.disabled():
        print("\n" + "\n".join(lines))
