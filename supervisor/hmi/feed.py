"""One scan as the HMI's JSON sample (pure: the caller gives the clocks).

Units on the wire to the page are SI, as everywhere inside twinrig; the page
shows mm, bar and V. Unknown values are ``None`` (JSON null), never NaN
(which JSON does not have). Alarm times are wall-clock seconds (the
supervisor's scan time is monotonic: ``wall_s - mono_s`` converts).

The keys, which the page and the run viewer share:

* ``t``: wall time of the scan; ``state``, ``phase``, ``profile``,
  ``profile_t`` (s into the running profile), ``scan``;
* ``alarms``: ``[{"name", "text", "reaction", "t"}]``, the latched ones;
* ``y1``, ``y2``, ``ref`` (the profile's reference at ``profile_t``, if the
  supervisor knows the profile's shape), ``sync`` (y1 - y2 reported by the
  controller), ``ps1``, ``ps2`` (supply), ``pa1``, ``pb1``, ``pa2``, ``pb2``
  (chambers), ``v1``, ``v2`` (valve commands, V), ``dz1``, ``dz2``
  (dead-zone break-points [right, left] in V, from the estimates of Eq. 30:
  b_r = (m_r b_r) / m_r, b_l = (m_l b_l) / m_l);
* ``di``, ``do``: the PLC image bits;
* ``timing``: the scan's lateness and missed scans, the heartbeats' ages, and
  the bus's view of the control loop (:mod:`supervisor.process.bus_watch`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from supervisor.inputs import SupervisorInputs
from supervisor.state_machine import SupervisorOutputs
from supervisor.telemetry import Telemetry


def num(x: float | None) -> float | None:
    """A JSON number, or None for unknown (None, NaN, inf)."""
    if x is None or not math.isfinite(x):
        return None
    return float(x)


def breakpoints(theta: tuple[float, float, float, float]) -> list[float | None]:
    """[b_r, b_l] in V from (m_r, m_r b_r, m_l, m_l b_l)."""
    m_r, mrbr, m_l, mlbl = theta
    return [num(mrbr / m_r) if m_r else None, num(mlbl / m_l) if m_l else None]


def sample(out: SupervisorOutputs, inputs: SupervisorInputs, telemetry: Telemetry, *,
           wall_s: float, mono_s: float, valve_v: Mapping[int, float] | None = None,
           bus: Mapping[str, Any] | None = None, reference_m: float | None = None,
           ) -> dict[str, Any]:
    offset = wall_s - mono_s
    a1, a2 = telemetry.axis1, telemetry.axis2
    tm = telemetry.timing
    v = valve_v or {}
    return {
        "t": wall_s, "state": out.state.name, "phase": out.phase, "profile": out.profile,
        "profile_t": num(out.profile_t_s), "scan": out.scan_cnt,
        "alarms": [{"name": a.name, "text": a.text, "reaction": a.reaction.name,
                    "t": a.t_s + offset} for a in out.alarms],
        "y1": num(inputs.position_m[0]), "y2": num(inputs.position_m[1]),
        "ref": num(reference_m), "sync": num(telemetry.sync_error_m),
        "ps1": num(a1.supply_pa), "ps2": num(a2.supply_pa),
        "pa1": num(a1.p1_pa), "pb1": num(a1.p2_pa), "pa2": num(a2.p1_pa), "pb2": num(a2.p2_pa),
        "v1": num(v.get(1)), "v2": num(v.get(2)),
        "dz1": breakpoints(a1.deadzone), "dz2": breakpoints(a2.deadzone),
        "di": dataclasses.asdict(inputs.di), "do": dataclasses.asdict(out.do),
        "timing": {
            "scan_period_s": num(tm.scan_period_s),
            "scan_lateness_s": {"p50": num(tm.scan_lateness_p50_s),
                                "p99": num(tm.scan_lateness_p99_s),
                                "max": num(tm.scan_lateness_max_s)},
            "missed_scans": tm.missed_scans,
            "hb_age_emulator_s": num(inputs.hb_age_emulator_s),
            "hb_age_controller_s": num(inputs.hb_age_controller_s),
            "bus": _clean(bus) if bus is not None else None,
        },
    }


def _clean(obj: Any) -> Any:
    """NaN and inf to None, through dicts and lists."""
    if isinstance(obj, float):
        return num(obj)
    if isinstance(obj, Mapping):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj
