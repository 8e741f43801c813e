"""The OPC UA tags' values at one scan, by node path (``"Supervisor.State"`` ...).

Pure (no asyncua): the scan loop's process works them out and sends those
that changed to the OPC UA server's process, which writes them
(``supervisor.opcua_server.SupervisorOpcServer.write_tags``). The address
space they fill is described in ``supervisor.opcua_server``. Unknown values
are NaN.
"""

from __future__ import annotations

import math

from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import ALARM_NAMES
from supervisor.state_machine import SupervisorOutputs
from supervisor.telemetry import Telemetry

NAN = math.nan
DI_NAMES = ("PumpRunning", "PressureOk", "LimitMin", "LimitMax", "AmpEnabled")


def tag_values(out: SupervisorOutputs, inputs: SupervisorInputs | None = None,
               telemetry: Telemetry | None = None, canopen: bool = False) -> dict[str, object]:
    """Every tag the scan's outputs (and, if given, inputs and telemetry) set; the
    ``CANopen`` folder's with ``canopen`` (a server built with CANopen nodes)."""
    v: dict[str, object] = {
        "Supervisor.State": int(out.state),
        "Supervisor.StateName": out.state.name,
        "Supervisor.Phase": out.phase,
        "Supervisor.Profile": out.profile or "",
        "Supervisor.ProfileTime_s": NAN if out.profile_t_s is None else out.profile_t_s,
        "Supervisor.ScanCount": out.scan_cnt,
    }
    latched = {a.name: a for a in out.alarms}
    v["Alarms.Active"] = [a.name for a in out.alarms]
    for name in ALARM_NAMES:
        a = latched.get(name)
        v[f"Alarms.{name}.Latched"] = a is not None
        v[f"Alarms.{name}.TripTime_s"] = NAN if a is None else a.t_s
    do = out.do
    for ax, (motor, unload, amp) in ((1, (do.motor_contactor_ax1, do.unload_valve_ax1,
                                          do.amp_enable_ax1)),
                                     (2, (do.motor_contactor_ax2, do.unload_valve_ax2,
                                          do.amp_enable_ax2))):
        v[f"Axis{ax}.MotorContactor"] = motor
        v[f"Axis{ax}.UnloadValveClosed"] = unload
        v[f"Axis{ax}.AmpEnable"] = amp
    if inputs is not None:
        di = inputs.di
        v["Supervisor.EStopPressed"] = di.estop_pressed
        for ax, bits in ((1, (di.pump_running_ax1, di.pressure_ok_ax1, di.limit_min_ax1,
                              di.limit_max_ax1, di.amp_enabled_ax1)),
                         (2, (di.pump_running_ax2, di.pressure_ok_ax2, di.limit_min_ax2,
                              di.limit_max_ax2, di.amp_enabled_ax2))):
            for name, bit in zip(DI_NAMES, bits, strict=True):
                v[f"Axis{ax}.{name}"] = bit
        v["Timing.HeartbeatAgeEmulator_s"] = _finite_or_nan(inputs.hb_age_emulator_s)
        v["Timing.HeartbeatAgeController_s"] = _finite_or_nan(inputs.hb_age_controller_s)
    if telemetry is not None:
        for ax, t in ((1, telemetry.axis1), (2, telemetry.axis2)):
            v[f"Axis{ax}.Position_m"] = t.pos_m
            v[f"Axis{ax}.SupplyPressure_Pa"] = t.supply_pa
            v[f"Axis{ax}.ChamberA_Pa"] = t.p1_pa
            v[f"Axis{ax}.ChamberB_Pa"] = t.p2_pa
            v[f"Axis{ax}.DeadZone"] = list(t.deadzone)
        v["Sync.Error_m"] = telemetry.sync_error_m
        tm = telemetry.timing
        v["Timing.ScanPeriod_s"] = tm.scan_period_s
        v["Timing.ScanLatenessP50_s"] = tm.scan_lateness_p50_s
        v["Timing.ScanLatenessP99_s"] = tm.scan_lateness_p99_s
        v["Timing.ScanLatenessMax_s"] = tm.scan_lateness_max_s
        v["Timing.MissedScans"] = tm.missed_scans
        if canopen and telemetry.canopen:
            v["CANopen.Syncs"] = telemetry.canopen_syncs
            for n in telemetry.canopen:
                v[f"CANopen.{n.role}.NmtState"] = n.nmt_state
                v[f"CANopen.{n.role}.HeartbeatAge_s"] = n.heartbeat_age_s
                v[f"CANopen.{n.role}.BootUps"] = n.boot_ups
                v[f"CANopen.{n.role}.EmcyCount"] = n.emcy_count
                v[f"CANopen.{n.role}.LastEmcy"] = n.last_emcy
    return v


def changed(values: dict[str, object], last: dict[str, object]) -> dict[str, object]:
    """The entries of ``values`` that differ from ``last`` (NaN equals NaN, in lists too),
    and ``last`` updated with them."""
    out: dict[str, object] = {}
    for k, val in values.items():
        if _same(last.get(k, _UNSET), val):
            continue
        out[k] = val
        last[k] = val
    return out


_UNSET = object()


def _same(a: object, b: object) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b or (_isnan(a) and _isnan(b))


def _isnan(v: object) -> bool:
    return isinstance(v, float) and math.isnan(v)


def _finite_or_nan(v: float) -> float:
    return v if math.isfinite(v) else NAN
