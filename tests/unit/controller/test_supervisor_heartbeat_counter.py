"""HB_SUPERVISOR starts and stops a supervised run: the controller's bus side takes it
only when its ALIVE_CNT moves on (a replayed RUNNING heartbeat starts nothing)."""

from __future__ import annotations

from io import StringIO

from bus.messages import Heartbeat, Process, SupervisorState
from controller.process.bus_side import ControllerIO
from runtime.config import load_config

S = SupervisorState


def test_a_supervisor_heartbeat_that_does_not_move_on_changes_nothing() -> None:
    cfg = load_config(None)
    codec = cfg.codec()
    log = StringIO()
    io = ControllerIO(cfg, codec, log)

    def hb(state: SupervisorState, alive: int) -> None:
        assert io.receive(Heartbeat(Process.SUPERVISOR, state, alive).to_message(codec))

    hb(S.READY, 7)
    hb(S.RUNNING, 8)
    assert io.supervisor_state == int(S.RUNNING)
    hb(S.OFF, 8)  # stuck (a replayed frame): would stop the run
    hb(S.OFF, 250)  # a stray frame with a right CRC
    assert io.supervisor_state == int(S.RUNNING)
    hb(S.STOPPING, 9)
    assert io.supervisor_state == int(S.STOPPING)
    assert io.supervisor_counter is not None and io.supervisor_counter.refused == 2
    assert io.rejected == 0  # no decode error: the frames were whole
    assert log.getvalue().splitlines() == [
        "controller: frame refused: HB_SUPERVISOR ALIVE_CNT stuck at 8",
        "controller: HB_SUPERVISOR ALIVE_CNT moves on again (2 frames refused: "
        "HB_SUPERVISOR ALIVE_CNT stuck at 8)"]
    off = ControllerIO(load_config(None, {"bus.counter_check": False}), codec)
    assert off.supervisor_counter is None
