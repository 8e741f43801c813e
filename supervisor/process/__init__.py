"""The supervisor process (`twinrig supervisor`): :mod:`.config` (its TOML
table), :mod:`.bus_side` (frames to the scan's input image and back; each scan
steps the pure sequence, :mod:`supervisor.state_machine`) and :mod:`.driver`
(the PLC scan loop, OPC UA, signals, readiness, results)."""
