"""The supervisor: the PLC/OPC layer of the rig (sequence, interlocks, operator tags).

* ``supervisor.state_machine``: the pure sequence, stepped once per PLC scan.
* ``supervisor.interlocks``: named interlocks, latched alarms and their reset rules.
* ``supervisor.inputs``: the input image one scan latches.
* ``twinrig.station_link``: the supervisor around an in-process ``emulator.station.Station``.
* ``supervisor.opcua_server``: the OPC UA server (asyncua) operators use; it runs in a
  process of its own (``supervisor.opcua_child``, fed by
  ``supervisor.process.opcua_link``); ``supervisor.opcua_config`` its settings,
  ``supervisor.opcua_tags`` the tag values a scan gives it (both without asyncua).
"""

from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import ALARM_NAMES, INTERLOCKS, Alarm, InterlockParams, Reaction
from supervisor.state_machine import (
    Command,
    CommandKind,
    CommandResult,
    Profile,
    SupervisorOutputs,
    SupervisorParams,
    SupervisorStateMachine,
)

__all__ = [
    "ALARM_NAMES",
    "INTERLOCKS",
    "Alarm",
    "Command",
    "CommandKind",
    "CommandResult",
    "InterlockParams",
    "Profile",
    "Reaction",
    "SupervisorInputs",
    "SupervisorOutputs",
    "SupervisorParams",
    "SupervisorStateMachine",
]
