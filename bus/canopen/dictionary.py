"""The CANopen object dictionaries of the emulated rig: the one source of truth.

Three node kinds (node ids from ``[canopen]`` in the config)::

    kind      profile        what it is                              default ids
    valve     CiA 408        proportional valve electronics, per axis  0x11, 0x12
    encoder   CiA 406        linear position transducer, per axis      0x21, 0x22
    io        CiA 401        pressure transducers + the PLC's DI/DO    0x30

:func:`build` makes a :class:`canopen.objectdictionary.ObjectDictionary` for a
kind and a node id; :func:`render_eds` writes it as an EDS (CiA 306, through
canopen's own exporter with a fixed file header, so the text depends on the
dictionary only). The shipped files ``bus/canopen/eds/twinrig-<kind>.eds``
are generated from here (``python -m bus.canopen.dictionary --write``; a test
checks shipped == generated). The node-dependent defaults (COB-IDs, the
serial number) are written ``$NODEID+...`` in the EDS, so one file serves
every node of a kind.

Identity (0x1018): vendor id ``VENDOR_ID`` (0x00000A3F, a fixed value of this
emulator, not a registered CiA vendor id), product code 0x408 / 0x406 / 0x401,
revision 1, serial number = the node id.

Default PDOs, all transmission type 1 (synchronous, every SYNC), COB-IDs of
the pre-defined connection set:

- valve RPDO1 0x200+id: 0x6040 control word (U16), 0x6300.1 spool setpoint
  (I16); TPDO1 0x180+id: 0x6041 status word (U16), 0x6301.1 actual spool
  position (I16). Setpoint and actual: +-16384 = +-100 % = +-10 V command
  (``SPOOL_FULL_SCALE``). TPDO2 (0x280+id) exists, disabled, for the master
  to map.
- encoder TPDO1 0x180+id: 0x6004 position (I32, steps of 0x6005.1, the
  linear measuring step in nm, default 1000 nm = 1 um), 0x6030.1 speed (I16,
  mm/s). TPDO2 disabled.
- io TPDO1 0x180+id: 0x6401.1..3 analog inputs of axis 1 (supply, chamber A,
  chamber B pressure; I16, 0x7FFF = the transducer's full scale, 0x2401.n in
  Pa: 10 MPa, so one step is 305 Pa), 0x6000.1 digital inputs 1..8 (U8);
  TPDO2 0x280+id: 0x6401.4..6 (axis 2's), 0x6000.2 digital inputs 9..16.
  RPDO1 0x200+id: 0x6200.1 digital outputs (U8). Two TPDOs because six
  16-bit inputs and a byte do not fit in one 8-byte frame.

Digital inputs (0x6000.1, bit n), see ``DI1_BITS`` / ``DI2_BITS``; digital
outputs (0x6200.1), ``DO_BITS``.

CiA 408 device states, as this valve implements them (``ValveState``; the
state machine is in ``emulator.process.canopen_side``). Control word
0x6040: bit 0 D (enable: 0 -> DISABLED), bit 1 H (hold), bit 2 M (device
mode active), bit 3 R (fault reset, on its rising edge). D+H -> HOLD, D+H+M
-> DEVICE_MODE_ACTIVE (through HOLD when set at once); a fault (command
timeout) -> FAULT_HOLD, spool centred, until R's rising edge -> DISABLED. The
setpoint moves the spool only in DEVICE_MODE_ACTIVE with the NMT state
OPERATIONAL; otherwise the spool is centred (0 V). Status word 0x6041: bits
0..2 D/H/M of the present state, bit 3 R (ready: no fault), bit 4 fault,
bit 5 supply pressure low, bit 6 command timeout, bits 8..11 the state's
number (``ValveState``), so a master need not decode the bit pattern.

EMCY (0x080 + id; ``EMCY_*``): 0x8250 RPDO (command) timeout (the valve:
spool centred, FAULT_HOLD; error register bit 4, communication), 0x3100
supply pressure low (CiA 301's class 0x3100, "mains voltage": the hydraulic
supply; the valve, while enabled, below 0x2300 kPa; error register bit 2,
voltage), 0xFF01 position outside the measuring range (the encoder; a vendor
code; error register bit 7, manufacturer), 0x8130 heartbeat consumer timeout
(any node consuming the master's heartbeat through 0x1016; bit 4), 0x0000
error reset (all cleared: a fault reset, or a warning gone).
"""

from __future__ import annotations

import argparse
import io
import sys
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Final

from canopen import objectdictionary as cod
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable
from canopen.objectdictionary.eds import export_eds

EDS_DIR: Final = Path(__file__).resolve().parent / "eds"
KINDS: Final = ("valve", "encoder", "io")
VENDOR_ID: Final = 0x00000A3F
PRODUCT_CODES: Final = {"valve": 0x408, "encoder": 0x406, "io": 0x401}
REVISION: Final = 1
#: CiA 301 0x1000: the profile number in the low 16 bits (408 / 406 / 401).
DEVICE_TYPES: Final = {"valve": 408, "encoder": 406, "io": 401}
DEVICE_NAMES: Final = {"valve": "twinrig CiA 408 proportional valve",
                       "encoder": "twinrig CiA 406 linear position transducer",
                       "io": "twinrig CiA 401 I/O (pressure transducers, PLC DI/DO)"}
SOFTWARE_VERSION: Final = "twinrig 0.1.0"

# defaults a deployment may change through [canopen] (and the master by SDO)
HEARTBEAT_MS: Final = 50
SYNC_WINDOW_US: Final = 4000
COMMAND_TIMEOUT_MS: Final = 15  # valve RPDO1 event timer (0x1400.5): 3 periods of 5 ms
SUPPLY_LOW_KPA: Final = 2000  # 0x2300: 40 % of the 5 MPa relief setting
ENCODER_STEP_NM: Final = 1000  # 0x6005.1
SPEED_STEP_UM_S: Final = 1000  # 0x6005.2: 0x6030 in mm/s
ANALOG_FULL_SCALE_PA: Final = 10_000_000  # 0x2401.n: the transducers' 0..10 MPa
ANALOG_MAX: Final = 0x7FFF
SPOOL_FULL_SCALE: Final = 16384  # 0x6300 / 0x6301: 16384 = 100 % = 10 V
SPOOL_FULL_SCALE_V: Final = 10.0
ENCODER_MIN_NM: Final = -2_000_000  # the measuring range: the 200 mm stroke +- 2 mm
ENCODER_MAX_NM: Final = 202_000_000

PDO_NOT_VALID: Final = 1 << 31
TRANSMISSION_SYNC: Final = 1


class ValveState(IntEnum):
    """CiA 408 device states (status word bits 8..11)."""

    NOT_READY = 0
    INIT = 1
    DISABLED = 2
    HOLD = 3
    DEVICE_MODE_ACTIVE = 4
    FAULT_HOLD = 5
    FAULT = 6


# control word 0x6040
CW_ENABLE: Final = 1 << 0  # D
CW_HOLD: Final = 1 << 1  # H
CW_ACTIVE: Final = 1 << 2  # M
CW_FAULT_RESET: Final = 1 << 3  # R (rising edge)
# status word 0x6041
SW_ENABLED: Final = 1 << 0
SW_HOLD: Final = 1 << 1
SW_ACTIVE: Final = 1 << 2
SW_READY: Final = 1 << 3
SW_FAULT: Final = 1 << 4
SW_SUPPLY_LOW: Final = 1 << 5
SW_COMMAND_TIMEOUT: Final = 1 << 6
SW_STATE_SHIFT: Final = 8

EMCY_NO_ERROR: Final = 0x0000
EMCY_SUPPLY_LOW: Final = 0x3100
EMCY_HEARTBEAT: Final = 0x8130
EMCY_RPDO_TIMEOUT: Final = 0x8250
EMCY_POSITION_RANGE: Final = 0xFF01
# error register 0x1001 bits
ERR_GENERIC: Final = 1 << 0
ERR_VOLTAGE: Final = 1 << 2
ERR_COMMUNICATION: Final = 1 << 4
ERR_MANUFACTURER: Final = 1 << 7

#: 0x6000.1 digital inputs 1..8 and 0x6000.2 9..16: bit -> the PLC input.
DI1_BITS: Final = ("pump_running_1", "pump_running_2", "pressure_ok_1", "pressure_ok_2",
                   "limit_min_1", "limit_max_1", "limit_min_2", "limit_max_2")
DI2_BITS: Final = ("estop", "amp_enabled_1", "amp_enabled_2")
#: 0x6200.1 digital outputs: bit -> the PLC output.
DO_BITS: Final = ("motor_1", "motor_2", "unload_closed_1", "unload_closed_2",
                  "amp_enable_1", "amp_enable_2")
#: 0x6401.n (and 0x2401.n): what each analog input measures.
ANALOG_INPUTS: Final = ("ps_ax1", "p1_ax1", "p2_ax1", "ps_ax2", "p1_ax2", "p2_ax2")

U8, U16, U32 = cod.UNSIGNED8, cod.UNSIGNED16, cod.UNSIGNED32
I8, I16, I32 = cod.INTEGER8, cod.INTEGER16, cod.INTEGER32
VSTR = cod.VISIBLE_STRING


@dataclass(frozen=True)
class Pdo:
    """One PDO's default: its number (1..), COB-ID base (+ node id), entries."""

    number: int
    cob_base: int
    entries: tuple[tuple[int, int, int], ...]  # (index, subindex, bits)
    enabled: bool = True


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (0x16xx / 0x1Axx sub n): index, sub-index, length."""
    return (index << 16) | (subindex << 8) | bits


#: The default PDOs of each kind: (RPDOs, TPDOs).
DEFAULT_PDOS: Final[dict[str, tuple[tuple[Pdo, ...], tuple[Pdo, ...]]]] = {
    "valve": ((Pdo(1, 0x200, ((0x6040, 0, 16), (0x6300, 1, 16))),),
              (Pdo(1, 0x180, ((0x6041, 0, 16), (0x6301, 1, 16))),
               Pdo(2, 0x280, (), enabled=False))),
    "encoder": ((),
                (Pdo(1, 0x180, ((0x6004, 0, 32), (0x6030, 1, 16))),
                 Pdo(2, 0x280, (), enabled=False))),
    "io": ((Pdo(1, 0x200, ((0x6200, 1, 8),)),),
           (Pdo(1, 0x180, ((0x6401, 1, 16), (0x6401, 2, 16), (0x6401, 3, 16),
                           (0x6000, 1, 8))),
            Pdo(2, 0x280, ((0x6401, 4, 16), (0x6401, 5, 16), (0x6401, 6, 16),
                           (0x6000, 2, 8))))),
}
MAX_MAPPED: Final = 8


# --------------------------------------------------------------------------- builders


def _var(name: str, index: int, sub: int, dtype: int, access: str, default: int | str | None,
         *, pdo: bool = False, relative: bool = False, description: str = "",
         unit: str = "", lo: int | None = None, hi: int | None = None) -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.pdo_mappable = pdo
    v.description = description
    v.unit = unit
    v.min, v.max = lo, hi
    if relative:
        # node-relative: "$NODEID+0x180" in the EDS; the value for node 0 here,
        # build() adds the node id
        assert isinstance(default, int)
        v.relative = True
        _put(v, default_raw=f"$NODEID+0x{default:X}", default=default)
    elif isinstance(default, int):
        _put(v, default=default,
             default_raw=f"0x{default:X}" if default >= 0 else str(default))
    elif default is not None:
        _put(v, default=default, default_raw=default)
    return v


def _put(obj: object, **attrs: object) -> None:
    """Attributes of canopen's objects that its annotations leave out or type too
    narrowly: ``default_raw`` (set by its own EDS reader, written by its exporter), a
    string ``default``, the PDO counts of ``DeviceInformation`` (annotated bool)."""
    for name, value in attrs.items():
        setattr(obj, name, value)


def _record(od: ObjectDictionary, name: str, index: int,
            subs: list[ODVariable], *, sub0_access: str = "ro") -> ODRecord:
    rec = ODRecord(name, index)
    top = max((s.subindex for s in subs), default=0)
    sub0 = _var("Highest sub-index supported", index, 0, U8, sub0_access, top)
    for v in (sub0, *subs):
        rec.add_member(v)
    od.add_object(rec)
    return rec


def _add(od: ObjectDictionary, v: ODVariable) -> None:
    od.add_object(v)


def _communication(od: ObjectDictionary, kind: str, *, heartbeat_ms: int,
                   sync_window_us: int) -> None:
    """The CiA 301 objects every node has."""
    _add(od, _var("Device type", 0x1000, 0, U32, "ro", DEVICE_TYPES[kind]))
    _add(od, _var("Error register", 0x1001, 0, U8, "ro", 0, pdo=True))
    errors = _record(od, "Pre-defined error field", 0x1003,
                     [_var(f"Standard error field {n}", 0x1003, n, U32, "ro", 0)
                      for n in range(1, 5)], sub0_access="rw")
    _put(errors[0], default=0, default_raw="0x0")  # sub 0: the number of errors logged
    _add(od, _var("COB-ID SYNC message", 0x1005, 0, U32, "rw", 0x80))
    _add(od, _var("Communication cycle period", 0x1006, 0, U32, "rw", 0, unit="us"))
    _add(od, _var("Synchronous window length", 0x1007, 0, U32, "rw", sync_window_us,
                  unit="us"))
    _add(od, _var("Manufacturer device name", 0x1008, 0, VSTR, "const", DEVICE_NAMES[kind]))
    _add(od, _var("Manufacturer software version", 0x100A, 0, VSTR, "const",
                  SOFTWARE_VERSION))
    _add(od, _var("COB-ID EMCY", 0x1014, 0, U32, "ro", 0x80, relative=True))
    _record(od, "Consumer heartbeat time", 0x1016,
            [_var("Consumer heartbeat time 1", 0x1016, 1, U32, "rw", 0,
                  description="bits 16..23 the producer's node id, 0..15 the time in ms "
                              "(0: not consumed)")])
    _add(od, _var("Producer heartbeat time", 0x1017, 0, U16, "rw", heartbeat_ms, unit="ms"))
    _record(od, "Identity object", 0x1018, [
        _var("Vendor-ID", 0x1018, 1, U32, "ro", VENDOR_ID),
        _var("Product code", 0x1018, 2, U32, "ro", PRODUCT_CODES[kind]),
        _var("Revision number", 0x1018, 3, U32, "ro", REVISION),
        _var("Serial number", 0x1018, 4, U32, "ro", 0, relative=True),
    ])
    _record(od, "Error behavior", 0x1029, [
        _var("Communication error", 0x1029, 1, U8, "rw", 0,
             description="0: to PRE-OPERATIONAL (from OPERATIONAL), 1: no change, "
                         "2: to STOPPED"),
    ])


def _pdos(od: ObjectDictionary, kind: str, command_timeout_ms: int) -> None:
    rpdos, tpdos = DEFAULT_PDOS[kind]
    for direction, pdos in (("R", rpdos), ("T", tpdos)):
        com_base, map_base = (0x1400, 0x1600) if direction == "R" else (0x1800, 0x1A00)
        for p in pdos:
            ci, mi = com_base + p.number - 1, map_base + p.number - 1
            cob = p.cob_base | (0 if p.enabled else PDO_NOT_VALID)
            subs = [_var("COB-ID", ci, 1, U32, "rw", cob, relative=True),
                    _var("Transmission type", ci, 2, U8, "rw", TRANSMISSION_SYNC)]
            if direction == "T":
                subs += [_var("Inhibit time", ci, 3, U16, "rw", 0, unit="100 us"),
                         _var("Event timer", ci, 5, U16, "rw", 0, unit="ms")]
            else:
                timer = command_timeout_ms if kind == "valve" else 0
                subs.append(_var("Event timer", ci, 5, U16, "rw", timer, unit="ms",
                                 description="deadline monitoring: no RPDO for this long "
                                             "is a command timeout (0: off)"))
            _record(od, f"{direction}PDO{p.number} communication parameter", ci, subs)
            entries = [_var(f"Mapped object {n}", mi, n, U32, "rw",
                            mapping_entry(*p.entries[n - 1]) if n <= len(p.entries) else 0)
                       for n in range(1, MAX_MAPPED + 1)]
            rec = _record(od, f"{direction}PDO{p.number} mapping parameter", mi, entries,
                          sub0_access="rw")
            _put(rec[0], default=len(p.entries), default_raw=f"0x{len(p.entries):X}")
    _put(od.device_information, nr_of_RXPDO=len(rpdos), nr_of_TXPDO=len(tpdos))


def _valve(od: ObjectDictionary) -> None:
    _add(od, _var("Supply pressure low limit", 0x2300, 0, U16, "rw", SUPPLY_LOW_KPA, unit="kPa",
                  description="enabled valve, supply below this: EMCY 0x3100 (warning)"))
    _add(od, _var("Control word", 0x6040, 0, U16, "rw", 0, pdo=True,
                  description="bit 0 D enable, 1 H hold, 2 M device mode active, "
                              "3 R fault reset (rising edge)"))
    _add(od, _var("Status word", 0x6041, 0, U16, "ro", 0, pdo=True,
                  description="bits 0..2 D/H/M, 3 ready, 4 fault, 5 supply low, "
                              "6 command timeout, 8..11 device state"))
    _add(od, _var("Device mode", 0x6042, 0, I8, "rw", 1,
                  description="1: setpoint from the bus"))
    _add(od, _var("Device control mode", 0x6043, 0, I8, "rw", 1,
                  description="1: spool position, open loop"))
    _record(od, "Spool position setpoint", 0x6300, [
        _var("Setpoint", 0x6300, 1, I16, "rw", 0, pdo=True,
             description="16384 = 100 % = 10 V command", lo=-SPOOL_FULL_SCALE,
             hi=SPOOL_FULL_SCALE)])
    _record(od, "Spool position actual value", 0x6301, [
        _var("Actual value", 0x6301, 1, I16, "ro", 0, pdo=True,
             description="16384 = 100 % spool stroke")])
    _record(od, "Spool position setpoint limit", 0x6320, [
        _var("Upper limit", 0x6320, 1, I16, "rw", SPOOL_FULL_SCALE),
        _var("Lower limit", 0x6320, 2, I16, "rw", -SPOOL_FULL_SCALE)])
    _add(od, _var("Dead band compensation type", 0x6342, 0, I8, "ro", 0,
                  description="0: off (the dead-zone is the controller's to find)"))


def _encoder(od: ObjectDictionary) -> None:
    _add(od, _var("Position value", 0x6004, 0, I32, "ro", 0, pdo=True,
                  description="in steps of 0x6005.1"))
    _record(od, "Linear encoder measuring step settings", 0x6005, [
        _var("Position step setting", 0x6005, 1, U32, "ro", ENCODER_STEP_NM, unit="nm"),
        _var("Speed step setting", 0x6005, 2, U32, "ro", SPEED_STEP_UM_S, unit="um/s")])
    _record(od, "Speed value", 0x6030, [
        _var("Speed value channel 1", 0x6030, 1, I16, "ro", 0, pdo=True, unit="mm/s")])
    _add(od, _var("Cyclic timer", 0x6200, 0, U16, "rw", 0, unit="ms",
                  description="0: on SYNC only"))
    _add(od, _var("Alarms", 0x6503, 0, U16, "ro", 0, pdo=True,
                  description="bit 0: position outside the measuring range"))
    _record(od, "Measuring range", 0x2600, [
        _var("Lowest position", 0x2600, 1, I32, "ro", ENCODER_MIN_NM, unit="nm"),
        _var("Highest position", 0x2600, 2, I32, "ro", ENCODER_MAX_NM, unit="nm")])


def _io(od: ObjectDictionary) -> None:
    _record(od, "Read input 8-bit", 0x6000, [
        _var(f"Digital inputs {8 * (n - 1) + 1}-{8 * n}", 0x6000, n, U8, "ro", 0, pdo=True,
             description=", ".join(f"bit {b}: {name}" for b, name in
                                   enumerate(DI1_BITS if n == 1 else DI2_BITS)))
        for n in (1, 2)])
    _record(od, "Write output 8-bit", 0x6200, [
        _var("Digital outputs 1-8", 0x6200, 1, U8, "rw", 0, pdo=True,
             description=", ".join(f"bit {b}: {name}" for b, name in enumerate(DO_BITS)))])
    _record(od, "Error mode output 8-bit", 0x6206, [
        _var("Error mode outputs 1-8", 0x6206, 1, U8, "rw", 0xFF,
             description="1 bits take their error value (0x6207) on a communication error")])
    _record(od, "Error value output 8-bit", 0x6207, [
        _var("Error value outputs 1-8", 0x6207, 1, U8, "rw", 0)])
    _record(od, "Read analog input 16-bit", 0x6401, [
        _var(f"Analog input {n} ({name})", 0x6401, n, I16, "ro", 0, pdo=True,
             description="0x7FFF = full scale (0x2401)")
        for n, name in enumerate(ANALOG_INPUTS, start=1)])
    _record(od, "Analog input full scale", 0x2401, [
        _var(f"Full scale {n} ({name})", 0x2401, n, U32, "ro", ANALOG_FULL_SCALE_PA, unit="Pa")
        for n, name in enumerate(ANALOG_INPUTS, start=1)])


_PROFILE: Final[dict[str, Callable[[ObjectDictionary], None]]] = {
    "valve": _valve, "encoder": _encoder, "io": _io}


def build(kind: str, node_id: int, *, heartbeat_ms: int = HEARTBEAT_MS,
          sync_window_us: int = SYNC_WINDOW_US,
          command_timeout_ms: int = COMMAND_TIMEOUT_MS) -> ObjectDictionary:
    """The object dictionary of a ``kind`` node (``KINDS``) at ``node_id``; the
    keyword values are the defaults of 0x1017, 0x1007 and the valve's RPDO1
    event timer."""
    if kind not in KINDS:
        raise ValueError(f"unknown CANopen node kind {kind!r} (valid: {', '.join(KINDS)})")
    if not 1 <= node_id <= 127:
        raise ValueError(f"a CANopen node id is 1..127, got {node_id}")
    od = ObjectDictionary()  # type: ignore[no-untyped-call]  # (canopen leaves it unannotated)
    od.node_id = node_id
    od.bitrate = 1_000_000
    info = od.device_information
    info.vendor_name = "twinrig"
    info.vendor_number = VENDOR_ID
    info.product_name = DEVICE_NAMES[kind]
    info.product_number = PRODUCT_CODES[kind]
    info.revision_number = REVISION
    info.order_code = f"twinrig-{kind}"
    info.simple_boot_up_slave = True
    info.simple_boot_up_master = False
    info.granularity = 8
    info.dynamic_channels_supported = False
    info.group_messaging = False
    info.LSS_supported = False
    info.allowed_baudrates = {1_000_000}
    _communication(od, kind, heartbeat_ms=heartbeat_ms, sync_window_us=sync_window_us)
    _pdos(od, kind, command_timeout_ms)
    _PROFILE[kind](od)
    for obj in od.values():
        for v in (obj.values() if isinstance(obj, ODRecord) else (obj,)):
            if v.relative:
                v.default = int(v.default) + node_id
    return od


# --------------------------------------------------------------------------- EDS


#: The EDS header: fixed, so that the file is a function of the dictionary alone.
FILE_INFO: Final = {
    "FileName": "",
    "FileVersion": 1,
    "FileRevision": 0,
    "EdsVersion": "4.0",
    "Description": "",
    "CreationTime": "12:00AM",
    "CreationDate": "12-17-2026",
    "CreatedBy": "twinrig (bus.canopen.dictionary)",
    "ModificationTime": "12:00AM",
    "ModificationDate": "12-17-2026",
    "ModifiedBy": "twinrig (bus.canopen.dictionary)",
}


def eds_path(kind: str) -> Path:
    """The shipped EDS of a node kind."""
    return EDS_DIR / f"twinrig-{kind}.eds"


def render_eds(kind: str) -> str:
    """The EDS text of a node kind (CiA 306; node-relative values as ``$NODEID+``)."""
    od = build(kind, 1)
    od.comments = (f"{DEVICE_NAMES[kind]}.\nGenerated by python -m bus.canopen.dictionary "
                   f"--write; do not edit.")
    info: dict[str, object] = dict(FILE_INFO)
    info["FileName"] = eds_path(kind).name
    info["Description"] = DEVICE_NAMES[kind]
    buf = io.StringIO()
    export_eds(od, buf, file_info=info)  # type: ignore[no-untyped-call]  # (as above)
    # canopen writes the line ends of the platform's text mode; the files are LF
    return buf.getvalue().replace("\r\n", "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bus.canopen.dictionary",
                                 description="The twinrig CANopen EDS files.")
    ap.add_argument("--write", action="store_true",
                    help=f"regenerate the shipped files in {EDS_DIR}")
    ap.add_argument("--check", action="store_true",
                    help="exit 1 when a shipped file differs from the dictionary")
    args = ap.parse_args(argv)
    stale = [k for k in KINDS if not eds_path(k).is_file()
             or eds_path(k).read_text() != render_eds(k)]
    if args.write:
        EDS_DIR.mkdir(exist_ok=True)
        for k in KINDS:
            eds_path(k).write_text(render_eds(k))
            print(eds_path(k))
        return 0
    for k in stale:
        print(f"{eds_path(k)}: differs from bus/canopen/dictionary.py (run with --write)",
              file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
