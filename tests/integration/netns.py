"""Hosts apart on one machine: Linux network namespaces joined by veth links.

:class:`Hosts` makes a hub namespace (the router's) and one namespace per
other host, each joined to the hub by a veth pair on a /30 of its own
(``10.203.<n>.0/30``: the hub is ``.1``, the host ``.2``), loopback up in
each; nothing is routed out of them. :meth:`Hosts.spawn` starts a process
inside a namespace (``ip netns exec``: the pid is the process's own), and
:meth:`Hosts.close` kills what is still running, by pid, BEFORE it deletes
the namespaces (a process in a deleted namespace keeps running, cut off).
Needs root and ``ip netns``; :func:`unavailable` says why not, for a skip.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tests.integration.runtime_helpers import ROOT

SUBNET = "10.203"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10,
                          check=check)


def unavailable() -> str | None:
    """Why namespaces cannot be made here (a skip reason), or ``None``."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2)"
    name = f"twr-probe-{os.getpid()}"
    made = _ip("netns", "add", name, check=False)
    if made.returncode != 0:
        return f"`ip netns add` fails: {made.stderr.strip()}"
    try:
        pair = _ip("-n", name, "link", "add", "p0", "type", "veth", "peer", "name", "p1",
                   check=False)
        if pair.returncode != 0:
            return f"no veth links: {pair.stderr.strip()}"
    finally:
        _ip("netns", "del", name, check=False)
    return None


def netem_unavailable() -> str | None:
    """Why ``tc qdisc ... netem`` (delay, jitter) cannot be used here, or ``None``."""
    if shutil.which("tc") is None:
        return "no `tc` (iproute2)"
    name = f"twr-netem-{os.getpid()}"
    _ip("netns", "add", name)
    try:
        _ip("-n", name, "link", "set", "lo", "up")
        r = subprocess.run(["ip", "netns", "exec", name, "tc", "qdisc", "add", "dev", "lo",
                            "root", "netem", "delay", "1ms"], capture_output=True, text=True,
                           timeout=10)
        if r.returncode != 0:
            return (f"this kernel has no sch_netem (tc netem: {r.stderr.strip()}); the delay "
                    "and jitter cases need it (a User-Mode Linux guest or a stock kernel)")
    finally:
        _ip("netns", "del", name, check=False)
    return None


#: The rig's allowances inside the User-Mode Linux guest (the namespace
#: tests there, the bench's delay sweep): its one CPU, several times slower
#: than the host's, runs the router, the emulator and the controller, and
#: stalls any of them for tens to hundreds of milliseconds on a loaded host
#: (measured there: sensor age p50 35-840 ms at the defaults, the controller
#: faulting on stale samples with no delay at all). The allowances of the
#: other guest tests (``test_socketcan_guest.py``).
GUEST_ALLOWANCES = """
[timing]
max_sample_age_s = 0.5
rt_priority = 0
ready_timeout_s = 60.0
[emulator]
command_timeout_s = 0.2
[controller]
sync_error_max_m = 0.05
following_error_max_m = 0.05
"""


def merged_toml(*docs: str) -> str:
    """TOML documents of ``[table]`` / ``key = value`` lines, merged one table
    each (TOML tables may not repeat; a later key is appended after the earlier)."""
    tables: dict[str, list[str]] = {}
    for doc in docs:
        table = ""
        for line in doc.splitlines():
            if line.startswith("["):
                table = line
            elif line.strip():
                tables.setdefault(table, []).append(line)
    return "".join(f"{t}\n" + "".join(f"{ln}\n" for ln in lines) for t, lines in tables.items())


def nft_unavailable() -> str | None:
    """Why nftables cannot drop packets here, or ``None``."""
    if shutil.which("nft") is None:
        return "no `nft` (apt-get install nftables)"
    return None


@dataclass
class Hosts:
    """A hub namespace and hosts linked to it (module docstring)."""

    tag: str = field(default_factory=lambda: str(os.getpid()))
    hub: str = ""
    hosts: dict[str, str] = field(default_factory=dict)
    links: dict[str, tuple[str, str]] = field(default_factory=dict)
    """host -> (its veth in the hub, its veth in the host)"""
    addrs: dict[str, str] = field(default_factory=dict)
    """host -> the hub's address on that host's link"""
    procs: list[subprocess.Popen[str]] = field(default_factory=list)
    _made: list[str] = field(default_factory=list)

    def make(self, names: Sequence[str]) -> None:
        self.hub = self._netns("hub")
        for n, name in enumerate(names, 1):
            ns = self._netns(name)
            self.hosts[name] = ns
            hub_if, host_if = f"h{n}-{self.tag}"[:15], f"v{n}-{self.tag}"[:15]
            _ip("-n", self.hub, "link", "add", hub_if, "type", "veth", "peer", "name", host_if,
                "netns", ns)
            _ip("-n", self.hub, "addr", "add", f"{SUBNET}.{n}.1/30", "dev", hub_if)
            _ip("-n", ns, "addr", "add", f"{SUBNET}.{n}.2/30", "dev", host_if)
            _ip("-n", self.hub, "link", "set", hub_if, "up")
            _ip("-n", ns, "link", "set", host_if, "up")
            self.links[name] = (hub_if, host_if)
            self.addrs[name] = f"{SUBNET}.{n}.1"

    def _netns(self, name: str) -> str:
        ns = f"twr-{name}-{self.tag}"
        _ip("netns", "add", ns)
        self._made.append(ns)
        _ip("-n", ns, "link", "set", "lo", "up")
        return ns

    def spawn(self, host: str, argv: Sequence[str], *, stdout: int | None = subprocess.PIPE,
              stderr: int | None = subprocess.PIPE, log: Path | None = None) -> \
            subprocess.Popen[str]:
        """``argv`` in namespace ``host`` (``"hub"`` or a host name), in the
        repository, in a session of its own; stderr to ``log`` if given."""
        ns = self.hub if host == "hub" else self.hosts[host]
        err = log.open("w") if log is not None else None
        try:
            p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], cwd=ROOT, text=True,
                                 stdout=stdout, stderr=err if err is not None else stderr,
                                 start_new_session=True, env={**os.environ,
                                                              "PYTHONUNBUFFERED": "1"})
        finally:
            if err is not None:
                err.close()
        self.procs.append(p)
        return p

    def link(self, host: str, up: bool) -> None:
        """Take ``host``'s link down or up (at the host's end)."""
        _ip("-n", self.hosts[host], "link", "set", self.links[host][1],
            "up" if up else "down")

    def drop(self, host: str, percent: int) -> None:
        """Drop ``percent`` % of the packets ``host`` sends on its link, at random
        (nftables in its namespace; the rule counts what it dropped)."""
        dev = self.links[host][1]
        ruleset = (f"table inet twr {{\n  chain out {{\n"
                   f"    type filter hook output priority 0;\n"
                   f"    oifname \"{dev}\" numgen random mod 100 < {percent} counter drop\n"
                   f"  }}\n}}\n")
        subprocess.run(["ip", "netns", "exec", self.hosts[host], "nft", "-f", "-"],
                       input=ruleset, text=True, check=True, timeout=10, capture_output=True)

    def dropped(self, host: str) -> int:
        """Packets the :meth:`drop` rule dropped so far."""
        out = subprocess.run(["ip", "netns", "exec", self.hosts[host], "nft", "list", "table",
                              "inet", "twr"], capture_output=True, text=True, check=True,
                             timeout=10).stdout
        m = re.search(r"counter packets (\d+)", out)
        return int(m.group(1)) if m else 0

    def tcp_retransmits(self, host: str) -> int:
        """TCP segments resent from ``host``'s namespace (its own /proc/net/snmp)."""
        text = subprocess.run(["ip", "netns", "exec", self.hosts[host], "cat",
                               "/proc/net/snmp"], capture_output=True, text=True, check=True,
                              timeout=10).stdout
        head, values = [ln.split() for ln in text.splitlines() if ln.startswith("Tcp:")][:2]
        return int(values[head.index("RetransSegs")])

    def close(self) -> None:
        """Kill what runs (SIGKILL by pid, its session too), then delete the namespaces."""
        for p in self.procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)
            for fh in (p.stdout, p.stderr):
                if fh is not None:
                    fh.close()
        for ns in reversed(self._made):
            _ip("netns", "del", ns, check=False)
        self._made.clear()

    def netem(self, hosts: Sequence[str], delay_ms: float, jitter_ms: float = 0.0) -> None:
        """``tc netem delay`` (and jitter) on both ends of each of ``hosts``'
        links (one delayed hop each way per link); 0 ms: no qdisc (the default)."""
        spec = ["delay", f"{delay_ms}ms"] + ([f"{jitter_ms}ms"] if jitter_ms else [])
        for host in hosts:
            hub_if, host_if = self.links[host]
            for ns, dev in ((self.hub, hub_if), (self.hosts[host], host_if)):
                if delay_ms or jitter_ms:
                    argv = ["tc", "qdisc", "replace", "dev", dev, "root", "netem", *spec]
                else:
                    argv = ["tc", "qdisc", "del", "dev", dev, "root"]
                r = subprocess.run(["ip", "netns", "exec", ns, *argv], capture_output=True,
                                   text=True, timeout=10, check=False)
                if r.returncode != 0 and (delay_ms or jitter_ms):
                    raise RuntimeError(f"{' '.join(argv)} in {ns}: {r.stderr.strip()}")

    def netem_packets(self, hosts: Sequence[str]) -> int:
        """Packets the netem qdiscs on ``hosts``' links sent so far (``tc -s qdisc``)."""
        total = 0
        for host in hosts:
            hub_if, host_if = self.links[host]
            for ns, dev in ((self.hub, hub_if), (self.hosts[host], host_if)):
                out = subprocess.run(["ip", "netns", "exec", ns, "tc", "-s", "qdisc", "show",
                                      "dev", dev], capture_output=True, text=True, check=True,
                                     timeout=10).stdout
                if "netem" in out:
                    m = re.search(r"Sent \d+ bytes (\d+) pkt", out)
                    total += int(m.group(1)) if m else 0
        return total

    def route_through_hub(self) -> None:
        """Let the hosts reach each other through the hub's kernel (IP
        forwarding in the hub, a route to the others in each host): for
        peer-to-peer links across namespaces, with no router process."""
        subprocess.run(["ip", "netns", "exec", self.hub, "sysctl", "-qw",
                        "net.ipv4.ip_forward=1"], check=True, timeout=10, capture_output=True)
        for name, ns in self.hosts.items():
            _ip("-n", ns, "route", "add", f"{SUBNET}.0.0/16", "via", self.addrs[name])

    def host_addr(self, host: str) -> str:
        """``host``'s own address on its link."""
        return self.addrs[host].rsplit(".", 1)[0] + ".2"

    def delete(self, host: str) -> None:
        """Remove ``host``'s namespace now (its link goes with it), processes or not."""
        ns = self.hosts[host]
        _ip("netns", "del", ns, check=False)
        with contextlib.suppress(ValueError):
            self._made.remove(ns)
        deadline = time.monotonic() + 2.0
        while Path(f"/run/netns/{ns}").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
