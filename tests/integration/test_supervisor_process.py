"""The supervisor on the bus against the real emulator process (realtime, Zenoh on loopback).

The test plays the controller (its heartbeat) and watches the bus: the
supervisor brings the emulated rig from unpressurised to RUNNING over
PLC_DO / PLC_DI, and when the controller's heartbeat stops it latches
HEARTBEAT_CONTROLLER and sends the e-stop image within the heartbeat
timeout plus one scan (plus the bus), after which the emulator reports its
amplifiers disabled.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from pathlib import Path

import can
import pytest

from bus.codec import Codec
from bus.messages import (
    Heartbeat,
    PlcOutputs,
    Process,
    ProcessState,
    SupervisorState,
    from_decoded,
)
from bus.transport import open_bus
from supervisor.process.bus_side import BusSupervisor, fault_code
from supervisor.process.config import SupervisorProcessConfig, load_process_config
from supervisor.process.driver import serve
from supervisor.process.scan_loop import ScanLoop
from supervisor.state_machine import Command, SupervisorOutputs
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig

pytestmark = pytest.mark.timeout(60)

S = SupervisorState


class Watcher:
    """The test's own bus: sends the controller's heartbeat, records what the supervisor sends."""

    def __init__(self, url: str, codec: Codec) -> None:
        self.bus = open_bus(url)
        self.codec = codec
        self.beating = True
        self.last_hb_sent = -math.inf
        self.estop_do_at: float | None = None
        self.estop_hb_at: float | None = None
        self.supervisor_states: list[int] = []

    async def run(self, stop: asyncio.Event) -> None:
        alive = 0
        next_hb = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if self.beating and now >= next_hb:
                alive = (alive + 1) & 0xFF
                self.bus.send(Heartbeat(Process.CONTROLLER, ProcessState.READY, alive)
                              .to_message(self.codec))
                self.last_hb_sent = time.monotonic()
                next_hb += 0.1
            while (msg := self.bus.recv(timeout=0)) is not None:
                self._seen(msg, time.monotonic())
            await asyncio.sleep(0.002)

    def _seen(self, msg: can.Message, t: float) -> None:
        d = self.codec.try_decode(msg)
        if d is None:
            return
        rec = from_decoded(d)
        if isinstance(rec, PlcOutputs) and rec.estop_cmd and self.estop_do_at is None:
            self.estop_do_at = t
        if isinstance(rec, Heartbeat) and rec.process is Process.SUPERVISOR:
            self.supervisor_states.append(int(rec.state))
            if rec.state is S.ESTOP and self.estop_hb_at is None:
                self.estop_hb_at = t


async def until(pred, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.005)


def test_config_file_and_overrides(tmp_path: Path) -> None:
    f = tmp_path / "sup.toml"
    f.write_text(
        '[emulator]\nclock = "realtime"\n'  # other tables are someone else's
        '[supervisor]\ntransport = "zenoh:x"\nscan_s = 0.02\nopcua_enabled = false\n'
        '[supervisor.interlocks]\nheartbeat_timeout_s = 0.5\n'
        '[supervisor.opcua]\nport = 4999\n'
        '[[supervisor.opcua.users]]\nname = "op"\npassword = "pw"\n')
    cfg = load_process_config(f, {"opcua_port": 5000, "transport": None})
    assert cfg.transport == "zenoh:x" and cfg.sequence.scan_s == 0.02 and not cfg.opcua_enabled
    assert cfg.sequence.interlocks.heartbeat_timeout_s == 0.5
    assert cfg.opcua.port == 5000 and cfg.opcua.users[0].check("pw")
    default = load_process_config(None)
    assert default.opcua.endpoint == "opc.tcp://127.0.0.1:4840" and default.opcua_enabled
    for bad, match in (('[supervisor]\nscan = 1\n', "unknown keys"),
                       ('[supervisor]\nscan_s = -1\n', "scan_s"),
                       ('[supervisor]\nopcua_enabled = 1\n', "opcua_enabled"),
                       ('[supervisor.interlocks]\nheartbeat_timeout = 1\n', "heartbeat_timeout")):
        f.write_text(bad)
        with pytest.raises(Exception, match=match) as exc:
            load_process_config(f)
        assert type(exc.value).__name__ == "SupervisorConfigError"


def test_node_counts_garbage_and_reports_its_alarm_in_the_heartbeat() -> None:
    codec = Codec()
    sent: list[can.Message] = []
    frames = [can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False),
              can.Message(arbitration_id=0x101, data=b"\xff", is_extended_id=False)]
    t = [0.0]
    node = BusSupervisor(SupervisorProcessConfig(opcua_enabled=False), codec,
                         lambda: frames.pop() if frames else None, sent.append, lambda: t[0])
    out = node.scan([Command.estop()])
    assert node.rejected == 2 and node.frames_in == 0
    names = [codec.try_decode(m).name for m in sent]  # type: ignore[union-attr]
    assert names == ["PLC_DO", "HB_SUPERVISOR"]
    hb = from_decoded(codec.decode(sent[1]))
    assert isinstance(hb, Heartbeat) and hb.state is S.ESTOP
    assert hb.fault_code == fault_code(out) > 0
    do = from_decoded(codec.decode(sent[0]))
    assert isinstance(do, PlcOutputs) and do.estop_cmd
    # PLC_DO every second scan when unchanged, heartbeat every 100 ms
    for _ in range(10):
        t[0] += 0.01
        node.scan()
    names = [codec.try_decode(m).name for m in sent[2:]]  # type: ignore[union-attr]
    assert names.count("PLC_DO") == 5 and names.count("HB_SUPERVISOR") == 1


async def test_sequence_and_heartbeat_loss_over_the_bus(tmp_path: Path) -> None:
    port = free_port()
    emu_cfg = tmp_path / "emulator.toml"
    emu_cfg.write_text(
        f'[emulator]\ntransport = "zenoh:twinrig?listen=tcp/127.0.0.1:{port}"\n'
        'clock = "realtime"\npressurised = false\nstart_mm = 20.0\n')
    connect = f"zenoh:twinrig?connect=tcp/127.0.0.1:{port}"
    codec = Codec()
    emulator = twinrig("emulator", "--config", str(emu_cfg))
    with reaped(emulator):
        read_until(emulator, "READY emulator", 30.0)
        cfg = dataclasses.replace(SupervisorProcessConfig(opcua_enabled=False), transport=connect)
        bus = open_bus(connect)
        watcher = Watcher(connect, codec)
        stop = asyncio.Event()
        got: dict[str, object] = {}

        def ready(node: BusSupervisor, loop: ScanLoop, server: object) -> None:
            got["node"], got["loop"] = node, loop

        tasks: list[asyncio.Task[object]] = []
        try:
            tasks.append(asyncio.create_task(watcher.run(stop)))
            tasks.append(asyncio.create_task(serve(cfg, bus, stop, ready)))
            await until(lambda: "node" in got, 10.0, "supervisor scanning")
            node: BusSupervisor = got["node"]  # type: ignore[assignment]
            loop: ScanLoop = got["loop"]  # type: ignore[assignment]
            timeout = cfg.sequence.interlocks.heartbeat_timeout_s
            await until(lambda: node.inputs.hb_age_emulator_s < 0.2
                        and node.inputs.hb_age_controller_s < 0.2, 10.0, "both heartbeats")

            def state() -> S:
                return node.machine.state

            res = await loop.submit(Command.select_profile("step"))
            assert res.accepted
            t0 = time.monotonic()
            res = await loop.submit(Command.start())
            assert res.accepted, res.reason
            await until(lambda: state() is S.PRESSURISED, 10.0, "pressurised")
            t_press = time.monotonic() - t0
            assert 0.9 < t_press < 4.0  # the emulated pumps' real-time run-up and charge
            assert node.inputs.supply_pa[0] is not None and node.inputs.supply_pa[0] > 4.0e6
            assert (await loop.submit(Command.start())).accepted
            await until(lambda: state() is S.READY, 2.0, "ready")
            assert (await loop.submit(Command.start())).accepted
            assert state() is S.RUNNING
            await asyncio.sleep(0.3)
            assert state() is S.RUNNING and node.di.amp_enabled_ax1

            # the controller dies
            watcher.beating = False
            await asyncio.sleep(0.01)
            t_last = watcher.last_hb_sent
            await until(lambda: state() is not S.RUNNING, 2.0, "e-stop")
            out: SupervisorOutputs = node.machine.last
            assert out.state is S.ESTOP and out.alarm_names == ("HEARTBEAT_CONTROLLER",)
            await until(lambda: watcher.estop_do_at is not None
                        and watcher.estop_hb_at is not None, 1.0, "e-stop frames")
            assert watcher.estop_do_at is not None
            latency = watcher.estop_do_at - t_last
            late = loop.timing().scan_lateness_max_s
            # timeout + one scan at the supervisor; the rest is the bus and this loaded host
            assert timeout < latency <= timeout + cfg.sequence.scan_s + late + 0.1, latency
            await until(lambda: not node.di.amp_enabled_ax1 and not node.di.amp_enabled_ax2,
                        0.5, "emulator reports the amplifiers off")
            assert int(S.RUNNING) in watcher.supervisor_states
            # reset is refused until the controller is back
            assert not (await loop.submit(Command.reset())).accepted
            watcher.beating = True
            await until(lambda: node.inputs.hb_age_controller_s < 0.2, 2.0, "heartbeat back")
            assert (await loop.submit(Command.reset())).accepted
            assert state() is S.OFF
        finally:
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
            bus.shutdown()
            watcher.bus.shutdown()
        emulator.send_signal(2)
        read_until(emulator, "STOPPED emulator", 10.0)
