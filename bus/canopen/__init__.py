"""CANopen (CiA 301) for the rig: the object dictionaries of its devices and their EDS.

- :mod:`bus.canopen.dictionary`  the one source of truth: the valve (CiA 408), encoder
  (CiA 406) and I/O (CiA 401) dictionaries, their PDOs, device states and EMCY codes;
  the shipped EDS files in ``eds/`` are generated from it
- :mod:`bus.canopen.load`        the worst-case bus load of the CANopen schedule
"""
