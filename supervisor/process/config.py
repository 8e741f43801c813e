"""The supervisor process's settings: the ``[supervisor]`` table of a deployment's
TOML (sequence, interlocks, profiles, OPC UA, bus), loaded once with one-line errors."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus import DBC_PATH
from paper.arx import PAPER_PERIOD_S
from runtime.config import CanopenConfig
from runtime.output import UserError, read_toml
from supervisor.hmi.config import HmiConfig
from supervisor.interlocks import InterlockParams
from supervisor.opcua_config import OpcUaConfig
from supervisor.plausibility import PlausibilityParams
from supervisor.state_machine import (
    Profile,
    SupervisorParams,
)


class SupervisorConfigError(UserError):
    """A bad [supervisor] setting; the message names the file and key."""


@dataclass(frozen=True)
class SupervisorProcessConfig:
    transport: str = "zenoh:twinrig?connect=tcp/127.0.0.1:7450"
    dbc: str = str(DBC_PATH)
    crc_check: bool = True
    """``[bus] crc_check`` of the same file (the processes share it): ``false``
    only for a fault scenario's mutant, logged loudly."""
    counter_check: bool = True
    """``[bus] counter_check`` of the same file: the counters of PLC_DI,
    HB_CONTROLLER and CTRL_STATUS must move on (``bus.counter``); ``false`` only
    for a fault scenario's mutant, logged loudly."""
    heartbeat_s: float = 0.1
    do_every_scans: int = 2
    controller_period_s: float = PAPER_PERIOD_S
    """``[timing] period_s`` of the same file: the controller's period, which turns
    its period counter (CTRL_STATUS ``TICK_LO``) into run time."""
    opcua_enabled: bool = True
    sequence: SupervisorParams = field(default_factory=SupervisorParams)
    opcua: OpcUaConfig = field(default_factory=OpcUaConfig)
    hmi: HmiConfig = field(default_factory=HmiConfig)
    """The web HMI (``[supervisor.hmi]``; off unless loaded from a file or asked for)."""
    auto: str = ""
    events: str = ""
    source: str = "defaults"
    canopen_nodes: tuple[tuple[str, int], ...] = ()
    """``[canopen]`` of the same file, when enabled: the nodes the supervisor
    listens to (``supervisor.canopen_watch``); empty: no CANopen network."""
    canopen_heartbeat_timeout_s: float = 0.15
    rt_priority: int = 15
    """SCHED_FIFO priority of the scan loop where allowed (0: normal priority).
    ``[supervisor] rt_priority``, else 5 below the control loops' ``[timing]
    rt_priority`` of the same file (20: 15; 0 there: 0 here)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.heartbeat_s) and self.heartbeat_s > 0.0):
            raise ValueError(f"heartbeat_s must be finite and > 0, got {self.heartbeat_s!r}")
        if not (isinstance(self.do_every_scans, int) and self.do_every_scans >= 1):
            raise ValueError(f"do_every_scans must be an int >= 1, got {self.do_every_scans!r}")


_TOP_KEYS = {"transport", "dbc", "heartbeat_s", "do_every_scans", "opcua_enabled", "opcua",
             "interlocks", "plausibility", "auto", "events", "rt_priority", "hmi"}
_SEQ_KEYS = ({f.name for f in dataclasses.fields(SupervisorParams)}
             - {"interlocks", "plausibility", "profiles"})


def load_process_config(path: str | Path | None = None,
                        overrides: Mapping[str, Any] | None = None) -> SupervisorProcessConfig:
    """The ``[supervisor]`` table of ``path`` (if given) with ``overrides`` (``None`` = not
    given) on top: ``transport``, ``opcua_port``, ``opcua_host``, ``opcua_enabled``,
    ``auto``, ``events``, ``hmi_port``, ``hmi_enabled``. Every mistake, one line
    each, in one :class:`SupervisorConfigError`."""
    source = "defaults"
    doc: dict[str, Any] = {}
    base = Path.cwd()
    if path is not None:
        source = str(path)
        doc = read_toml(path, "config file", SupervisorConfigError)
        base = Path(path).resolve().parent
    errs: list[str] = []
    cfg = _from_tables(doc, overrides or {}, base, errs)
    if errs or cfg is None:
        raise SupervisorConfigError("\n".join(f"{source}: {e}" for e in errs))
    return dataclasses.replace(cfg, source=source)


def check_tables(doc: Mapping[str, Any], base: Path) -> list[str]:
    """The mistakes of a deployment file's ``[supervisor]`` table (and the ``[bus]`` and
    ``[timing]`` keys it reads), one line each: what `twinrig experiment` checks before
    anything starts."""
    errs: list[str] = []
    _from_tables(doc, {}, base, errs)
    return errs


def _table(doc: Mapping[str, Any], name: str, where: str, errs: list[str],
           of: type | None = None) -> dict[str, Any]:
    """``doc[name]`` as a table (``{}`` if absent); with ``of`` (a dataclass), only its
    fields: every other key is an error."""
    value = doc.get(name, {})
    if not isinstance(value, dict):
        errs.append(f"{where} must be a table, got {value!r}")
        return {}
    if of is not None:
        known = {f.name for f in dataclasses.fields(of)}
        unknown = sorted(set(value) - known)
        if unknown:
            errs.append(f"{where} unknown keys {unknown} (valid: {', '.join(sorted(known))})")
        return {k: v for k, v in value.items() if k in known}
    return dict(value)


def _from_tables(doc: Mapping[str, Any], overrides: Mapping[str, Any], base: Path,
                 errs: list[str]) -> SupervisorProcessConfig | None:
    table = _table(doc, "supervisor", "[supervisor]", errs)
    timing = _table(doc, "timing", "[timing]", errs)
    bus_table = _table(doc, "bus", "[bus]", errs)
    ov = {k: v for k, v in overrides.items() if v is not None}

    def attempt(where: str, make: Any, default: Any) -> Any:
        try:
            return make()
        except (TypeError, ValueError) as exc:
            errs.extend(f"{where} {line}" for line in str(exc).splitlines())
            return default

    unknown = set(table) - _TOP_KEYS - _SEQ_KEYS
    if unknown:
        errs.append(f"[supervisor] unknown keys {sorted(unknown)} "
                    f"(valid: {', '.join(sorted(_TOP_KEYS | _SEQ_KEYS))})")
    opcua_table = _table(table, "opcua", "[supervisor.opcua]", errs)
    if "opcua_port" in ov:
        opcua_table["port"] = ov["opcua_port"]
    if "opcua_host" in ov:
        opcua_table["host"] = ov["opcua_host"]
    opcua_enabled = ov.get("opcua_enabled", table.get("opcua_enabled", True))
    if not isinstance(opcua_enabled, bool):
        errs.append(f"[supervisor] opcua_enabled must be true or false, got {opcua_enabled!r}")
    opcua = attempt("[supervisor.opcua]", lambda: OpcUaConfig.from_mapping(opcua_table, base),
                    OpcUaConfig())
    hmi_table = _table(table, "hmi", "[supervisor.hmi]", errs)
    if "hmi_port" in ov:
        hmi_table["port"] = ov["hmi_port"]
    if "hmi_enabled" in ov:
        hmi_table["enabled"] = ov["hmi_enabled"]
    hmi = attempt("[supervisor.hmi]", lambda: HmiConfig.from_mapping(hmi_table, base),
                  HmiConfig())
    interlocks = attempt("[supervisor.interlocks]", lambda: InterlockParams(
        **_table(table, "interlocks", "[supervisor.interlocks]", errs, InterlockParams)),
        InterlockParams())
    plausibility = attempt("[supervisor.plausibility]", lambda: PlausibilityParams(
        **_table(table, "plausibility", "[supervisor.plausibility]", errs,
                 PlausibilityParams)),
        PlausibilityParams())
    seq_kw = {k: table[k] for k in _SEQ_KEYS if k in table}
    if "bypass" in seq_kw:
        bypass = seq_kw["bypass"]
        if not (isinstance(bypass, list) and all(isinstance(n, str) for n in bypass)):
            errs.append(f"[supervisor] bypass must be a list of interlock names, "
                        f"got {bypass!r}")
            del seq_kw["bypass"]
        else:
            seq_kw["bypass"] = tuple(bypass)
    seq = attempt("[supervisor]", lambda: SupervisorParams(
        interlocks=interlocks, plausibility=plausibility, **seq_kw),
        SupervisorParams(interlocks=interlocks, plausibility=plausibility))
    auto = str(ov.get("auto", table.get("auto", "")))
    if auto:
        seq = attempt("[supervisor]", lambda: _with_auto_profile(seq, auto), seq)
    rt = 0
    if "rt_priority" in table:
        rt = attempt("[supervisor]", lambda: _scan_priority(table["rt_priority"],
                                                            "rt_priority"), 0)
    else:  # just below the control loops of the same deployment
        loops = attempt("[timing]", lambda: _scan_priority(timing.get("rt_priority", 20),
                                                           "rt_priority"), 0)
        rt = 0 if loops == 0 else max(1, loops - 5)
    events = str(ov.get("events", table.get("events", "")))
    if events and not Path(events).is_absolute():
        events = str((base if "events" not in ov else Path.cwd()) / events)
    crc_check = bus_table.get("crc_check", True)
    if not isinstance(crc_check, bool):
        errs.append(f"[bus] crc_check must be true or false, got {crc_check!r}")
    counter_check = bus_table.get("counter_check", True)
    if not isinstance(counter_check, bool):
        errs.append(f"[bus] counter_check must be true or false, got {counter_check!r}")
    dbc = str(table.get("dbc", DBC_PATH))
    if "dbc" in table and not Path(dbc).is_absolute():
        dbc = str(base / dbc)
    period = timing.get("period_s", PAPER_PERIOD_S)
    if isinstance(period, bool) or not isinstance(period, (int, float)) or not period > 0:
        errs.append(f"[timing] period_s must be a number > 0, got {period!r}")
    transport = str(ov.get("transport", table.get("transport",
                                                  SupervisorProcessConfig.transport)))
    numbers: dict[str, Any] = {}
    for key, kind, default in (("heartbeat_s", float, 0.1), ("do_every_scans", int, 2)):
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (
                kind is int and not isinstance(v, int)):
            errs.append(f"[supervisor] {key} must be a{'n integer' if kind is int else ' number'},"
                        f" got {v!r}")
            v = default
        numbers[key] = kind(v)
    co_table = {k: v for k, v in _table(doc, "canopen", "[canopen]", errs).items()
                if k != "master"}
    co = attempt("[canopen]", lambda: CanopenConfig(**co_table), CanopenConfig())
    canopen_nodes = tuple(co.node_ids().items()) if co.enabled else ()
    if errs:
        return None
    cfg: SupervisorProcessConfig | None = attempt(
        "[supervisor]", lambda: SupervisorProcessConfig(
        controller_period_s=float(period), transport=transport, dbc=dbc,
        crc_check=bool(crc_check), counter_check=bool(counter_check),
        opcua_enabled=bool(opcua_enabled), sequence=seq,
        opcua=opcua, hmi=hmi, auto=auto.partition(":")[0], events=events, rt_priority=rt,
        canopen_nodes=canopen_nodes, canopen_heartbeat_timeout_s=co.heartbeat_timeout_ms / 1e3,
        **numbers), None)
    return cfg


def _scan_priority(value: Any, table: str) -> int:
    """A checked SCHED_FIFO priority (0 = normal priority)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 99:
        raise ValueError(f"{table} must be an integer 0..99, got {value!r}")
    return int(value)


def _with_auto_profile(seq: SupervisorParams, auto: str) -> SupervisorParams:
    """``PROFILE[:SECONDS]``: the profile must exist; a duration replaces its own."""
    name, _, secs = auto.partition(":")
    prof = seq.profile(name)
    if prof is None:
        raise ValueError(f"auto: no profile {name!r} (profiles: "
                         f"{', '.join(p.name for p in seq.profiles)})")
    if not secs:
        return seq
    try:
        duration = float(secs)
    except ValueError:
        raise ValueError(f"auto: {auto!r}: the duration must be seconds, e.g. step:12") from None
    profiles = tuple(Profile(p.name, duration) if p.name == name else p for p in seq.profiles)
    return dataclasses.replace(seq, profiles=profiles)


