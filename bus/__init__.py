"""twinrig fieldbus: the DBC contract, its codec and the transports.

- ``bus/twinrig.dbc``   the message contract (classical CAN, 11-bit ids, 1 Mbit/s)
- :mod:`bus.codec`      bytes <-> typed values, over cantools; never imports a bus
- :mod:`bus.messages`   typed dataclasses per message family (AdcSample, DacCommand, ...)
- :mod:`bus.load`       worst-case bus load computed from the DBC
- :mod:`bus.zenoh_bus`  ``ZenohBus``: CAN frames over Zenoh, a python-can interface plugin
- :mod:`bus.transport`  ``open_bus(url)``, ``open_recorder(path)``, ``replay``
- :mod:`bus.faults`     ``FaultyBus``: seeded, time-windowed faults around any bus
                        (drop, corrupt, duplicate, garbage, burst loss, delay, reorder,
                        freeze, silence)
- :mod:`bus.canopen`    CANopen: the object dictionaries of the rig's devices (CiA 408
                        valves, CiA 406 encoders, CiA 401 I/O) and their EDS files
"""

from pathlib import Path

DBC_PATH = Path(__file__).with_name("twinrig.dbc")

__all__ = ["DBC_PATH"]
