"""Parameters of the emulated rig, SI units throughout.

Every default below is listed, with its source, in the README's parameter
table. "Table 2" means the paper's Table 2 (hardware of the test platform);
"calibrated" means fitted so that the open-loop 7 V step matches the paper's
identified ARX models of Table 1 (see `emulator.calibration`); "typical" means
a textbook or catalogue value for this class of component, chosen because the
paper does not give one.

Axis 1 and axis 2 differ on purpose (dead-zone, valve gain, spool time
constant, friction, leakage) so that they do not move alike: that difference
is what the synchronisation controller has to absorb.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from runtime.output import UserError, read_toml

# Table 2: piston 40 mm, rod 25 mm, stroke 200 mm.
PISTON_DIAMETER_M = 0.040
ROD_DIAMETER_M = 0.025
STROKE_M = 0.200


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
            raise ValueError(
                f"{type(obj).__name__}.{name} must be a finite number > 0, got {value!r}"
            )


def _non_negative(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
            raise ValueError(
                f"{type(obj).__name__}.{name} must be a finite number >= 0, got {value!r}"
            )


@dataclass(frozen=True)
class DeadZone:
    """Valve dead-zone of Eq. (20).

    u = m_r (v - b_r) for v >= b_r, 0 inside the band, m_l (v - b_l) for v <= b_l.

    Break-points in volts of valve input, slopes dimensionless (V/V).
    """

    m_r: float
    b_r_v: float
    m_l: float
    b_l_v: float

    def __post_init__(self) -> None:
        _positive(self, "m_r", "m_l")
        if not (0.0 <= self.b_r_v < 10.0):
            raise ValueError(f"DeadZone.b_r_v must be in [0, 10) V, got {self.b_r_v!r}")
        if not (-10.0 < self.b_l_v <= 0.0):
            raise ValueError(f"DeadZone.b_l_v must be in (-10, 0] V, got {self.b_l_v!r}")

    def as_delta(self) -> tuple[float, float, float, float]:
        """The paper's parameter vector delta = (m_r, m_r b_r, m_l, m_l b_l), Eq. (30)."""
        return (self.m_r, self.m_r * self.b_r_v, self.m_l, self.m_l * self.b_l_v)


@dataclass(frozen=True)
class AxisParams:
    """One valve-cylinder axis (paper Section 2.2)."""

    deadzone: DeadZone
    # Valve: flow Q = k_valve * x_s * sqrt(dp) per metering edge, Eq. (1) with
    # k_valve = C_d w x_v,max sqrt(2/rho); x_s in [-1, 1] is the normalised
    # spool opening after the dead-zone. Calibrated (see module docstring).
    k_valve_m3_s_sqrtpa: float = 1.0e-7
    spool_tau_s: float = 0.0057  # Eq. (18) T; calibrated from Table 1's real pole at z = 0.418
    full_scale_v: float = 10.0  # effective input giving full spool opening
    # Cylinder (Table 2 geometry).
    piston_area_m2: float = math.pi * PISTON_DIAMETER_M**2 / 4.0
    annulus_area_m2: float = math.pi * (PISTON_DIAMETER_M**2 - ROD_DIAMETER_M**2) / 4.0
    stroke_m: float = STROKE_M
    dead_volume_a_m3: float = 6.0e-5  # cap side: ports + 1 m of 10 mm hose, typical
    dead_volume_b_m3: float = 6.0e-5  # rod side, typical
    bulk_modulus_pa: float = 7.0e8  # effective, oil + hose + entrained air, typical
    leakage_m3_s_pa: float = 2.0e-12  # internal (piston seal) leakage C_i, Eq. (2), typical
    # Mechanics, Eq. (12).
    mass_kg: float = 50.0  # piston + rod + inertia load; gives omega_h ~ 420 rad/s like Table 1
    viscous_n_s_m: float = 2000.0
    coulomb_n: float = 120.0
    stribeck_n: float = 200.0  # static (breakaway) friction
    stribeck_vel_m_s: float = 0.004
    # LuGre friction (Canudas de Wit et al., IEEE TAC 40(3), 1995): sticks below
    # breakaway (no creep), smooth, Stribeck curve at steady sliding.
    bristle_stiffness_n_m: float = 5.0e6  # sigma_0: ~40 um presliding at breakaway, typical
    bristle_damping_n_s_m: float = 2.0e4  # sigma_1, faded out with exp(-(v/v_s)^2)
    stop_stiffness_n_m: float = 5.0e7  # end stops at 0 and stroke
    stop_damping_n_s_m: float = 5.0e4
    orifice_transition_pa: float = 1.0e5  # laminar region of the regularised sqrt

    def __post_init__(self) -> None:
        _positive(
            self,
            "k_valve_m3_s_sqrtpa",
            "spool_tau_s",
            "full_scale_v",
            "piston_area_m2",
            "annulus_area_m2",
            "stroke_m",
            "dead_volume_a_m3",
            "dead_volume_b_m3",
            "bulk_modulus_pa",
            "mass_kg",
            "bristle_stiffness_n_m",
            "stop_stiffness_n_m",
            "orifice_transition_pa",
            "stribeck_vel_m_s",
        )
        _non_negative(
            self,
            "leakage_m3_s_pa",
            "viscous_n_s_m",
            "coulomb_n",
            "stribeck_n",
            "stop_damping_n_s_m",
            "bristle_damping_n_s_m",
        )
        if self.annulus_area_m2 >= self.piston_area_m2:
            raise ValueError("AxisParams.annulus_area_m2 must be smaller than piston_area_m2")
        if self.stribeck_n < self.coulomb_n:
            raise ValueError("AxisParams.stribeck_n (static friction) must be >= coulomb_n")


@dataclass(frozen=True)
class SupplyParams:
    """One power unit (Fig. 1: motor, pump, check valve, relief, unloading valve, accumulator)."""

    pump_displacement_m3_rev: float = 10.0e-6  # 10 mL/rev (Table 2 prints "10 L/rev": a typo)
    motor_speed_rev_min: float = 1440.0  # Table 2
    volumetric_efficiency: float = 0.95  # typical gear pump
    motor_tau_s: float = 0.15  # run-up time constant of a 4-pole motor with pump, typical
    relief_crack_pa: float = 5.0e6  # relief valve setting, typical for a small test rig
    relief_override_pa: float = 0.5e6  # pressure rise from cracking to full pump flow
    unload_dp_pa: float = 0.5e5  # pressure drop across the open unloading valve at full flow
    line_volume_m3: float = 2.0e-3  # pump, filter, block and hoses, typical
    bulk_modulus_pa: float = 7.0e8
    accumulator_volume_m3: float = 0.7e-3  # 0.7 L bladder accumulator, typical
    accumulator_precharge_pa: float = 2.5e6  # ~50 % of the working pressure, the usual rule
    accumulator_polytropic: float = 1.4
    orifice_transition_pa: float = 1.0e5

    def __post_init__(self) -> None:
        _positive(
            self,
            "pump_displacement_m3_rev",
            "motor_speed_rev_min",
            "volumetric_efficiency",
            "motor_tau_s",
            "relief_crack_pa",
            "relief_override_pa",
            "unload_dp_pa",
            "line_volume_m3",
            "bulk_modulus_pa",
            "accumulator_precharge_pa",
            "accumulator_polytropic",
            "orifice_transition_pa",
        )
        _non_negative(self, "accumulator_volume_m3")
        if self.volumetric_efficiency > 1.0:
            raise ValueError("SupplyParams.volumetric_efficiency must be <= 1")

    @property
    def pump_flow_m3_s(self) -> float:
        """Delivered flow at rated motor speed: 10 mL/rev x 1440 rev/min x efficiency."""
        return (
            self.pump_displacement_m3_rev
            * self.motor_speed_rev_min
            / 60.0
            * self.volumetric_efficiency
        )

    @property
    def p_max_pa(self) -> float:
        """Highest pressure the power unit can make: relief at full pump flow."""
        return self.relief_crack_pa + self.relief_override_pa


@dataclass(frozen=True)
class CouplingParams:
    """Optional mechanical coupling of the two rods through a shared load, on y1 - y2."""

    stiffness_n_m: float = 0.0
    damping_n_s_m: float = 0.0

    def __post_init__(self) -> None:
        _non_negative(self, "stiffness_n_m", "damping_n_s_m")


# Axis 1 and 2: true dead-zones are unknown to the controller. The paper's
# initial estimates put both break-points at +-3.3 V; the true ones below are
# a few tenths of a volt away, and asymmetric, as on a worn 4WRA spool.
AXIS1_DEADZONE = DeadZone(m_r=1.00, b_r_v=2.80, m_l=1.10, b_l_v=-3.00)
AXIS2_DEADZONE = DeadZone(m_r=1.15, b_r_v=3.90, m_l=1.25, b_l_v=-2.40)


def _default_axis1() -> AxisParams:
    return AxisParams(
        deadzone=AXIS1_DEADZONE,
        k_valve_m3_s_sqrtpa=AXIS1_K_VALVE,
        spool_tau_s=0.0057,
        coulomb_n=120.0,
        stribeck_n=200.0,
        viscous_n_s_m=2000.0,
        leakage_m3_s_pa=2.0e-12,
    )


def _default_axis2() -> AxisParams:
    return AxisParams(
        deadzone=AXIS2_DEADZONE,
        k_valve_m3_s_sqrtpa=AXIS2_K_VALVE,
        spool_tau_s=0.0040,
        coulomb_n=150.0,
        stribeck_n=250.0,
        viscous_n_s_m=2500.0,
        leakage_m3_s_pa=3.0e-12,
        mass_kg=55.0,
    )


# Calibrated by `python -m emulator.calibration` (7 V step from 10 mm gives the
# Table 1 models' steady velocity, 0.1020 m/s for G1 and 0.1025 m/s for G2).
AXIS1_K_VALVE = 1.50895e-07
AXIS2_K_VALVE = 1.79736e-07


@dataclass(frozen=True)
class RigParams:
    axis1: AxisParams = field(default_factory=_default_axis1)
    axis2: AxisParams = field(default_factory=_default_axis2)
    supply1: SupplyParams = field(default_factory=SupplyParams)
    supply2: SupplyParams = field(default_factory=SupplyParams)
    coupling: CouplingParams = field(default_factory=CouplingParams)
    substeps_per_ms: int = 5  # RK4 step 0.2 ms; see emulator.integrator for why

    def __post_init__(self) -> None:
        if not (isinstance(self.substeps_per_ms, int) and 1 <= self.substeps_per_ms <= 100):
            raise ValueError(
                f"RigParams.substeps_per_ms must be an int in 1..100, got {self.substeps_per_ms!r}"
            )

    def axis(self, i: int) -> AxisParams:
        if i == 1:
            return self.axis1
        if i == 2:
            return self.axis2
        raise ValueError(f"axis must be 1 or 2, got {i!r}")

    def check_start(self, start_pos_m: tuple[float, float]) -> None:
        """Raise ValueError unless both start positions lie within their strokes."""
        for i, y in enumerate(start_pos_m):
            stroke = self.axis(i + 1).stroke_m
            if not 0.0 <= y <= stroke:
                raise ValueError(
                    f"start position of axis {i + 1} must be within 0..{stroke} m, got {y!r}"
                )

    def with_axis(self, i: int, axis: AxisParams) -> RigParams:
        if i == 1:
            return replace(self, axis1=axis)
        if i == 2:
            return replace(self, axis2=axis)
        raise ValueError(f"axis must be 1 or 2, got {i!r}")


# ---- packing into flat arrays for the compiled derivative -----------------
# Order of per-axis parameters in the packed vector (see hydraulics.py).
AXIS_FIELDS = (
    "k_valve_m3_s_sqrtpa",
    "spool_tau_s",
    "piston_area_m2",
    "annulus_area_m2",
    "stroke_m",
    "dead_volume_a_m3",
    "dead_volume_b_m3",
    "bulk_modulus_pa",
    "leakage_m3_s_pa",
    "mass_kg",
    "viscous_n_s_m",
    "coulomb_n",
    "stribeck_n",
    "stribeck_vel_m_s",
    "bristle_stiffness_n_m",
    "bristle_damping_n_s_m",
    "stop_stiffness_n_m",
    "stop_damping_n_s_m",
    "orifice_transition_pa",
)
SUPPLY_FIELDS = (
    "pump_flow_m3_s",
    "motor_tau_s",
    "relief_crack_pa",
    "relief_override_pa",
    "unload_dp_pa",
    "line_volume_m3",
    "bulk_modulus_pa",
    "accumulator_volume_m3",
    "accumulator_precharge_pa",
    "accumulator_polytropic",
    "orifice_transition_pa",
)
N_AXIS_P = len(AXIS_FIELDS)
N_SUPPLY_P = len(SUPPLY_FIELDS)
N_P = 2 * (N_AXIS_P + N_SUPPLY_P) + 2


def pack(params: RigParams) -> np.ndarray:
    """Flatten RigParams into the float64 vector the compiled model reads."""
    out: list[float] = []
    for ax, sup in ((params.axis1, params.supply1), (params.axis2, params.supply2)):
        out.extend(float(getattr(ax, name)) for name in AXIS_FIELDS)
        out.extend(float(getattr(sup, name)) for name in SUPPLY_FIELDS)
    out.append(params.coupling.stiffness_n_m)
    out.append(params.coupling.damping_n_s_m)
    return np.asarray(out, dtype=np.float64)


def field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


# ---- the rig-parameters file (TOML) ----------------------------------------
# Tables: [axis1] / [axis2] (every AxisParams field, the dead-zone in
# [axisN.deadzone]), [supply1] / [supply2] (SupplyParams), [coupling]
# (CouplingParams), and substeps_per_ms at the top. Key names are the
# dataclasses' own, so their units are in the names (SI). A key a file does
# not name keeps its default: a partial file overrides only what it names.

class RigFileError(UserError):
    """A bad rig-parameters file: every mistake found, one line each."""


_RIG_TABLES: dict[str, type] = {"axis1": AxisParams, "axis2": AxisParams,
                                "supply1": SupplyParams, "supply2": SupplyParams,
                                "coupling": CouplingParams}


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _merge(src: str, where: str, base: Any, table: object, errs: list[str]) -> Any:
    """``base`` (a frozen dataclass) with the keys of ``table`` replaced; None on a mistake."""
    if not isinstance(table, dict):
        errs.append(f"{src}: [{where}] must be a table")
        return None
    names = field_names(type(base))
    changes: dict[str, Any] = {}
    ok = True
    for key, value in table.items():
        if key == "deadzone" and isinstance(base, AxisParams):
            dz = _merge(src, f"{where}.deadzone", base.deadzone, value, errs)
            ok = ok and dz is not None
            if dz is not None:
                changes["deadzone"] = dz
        elif key not in names or key == "deadzone":
            valid = ", ".join(n for n in names if n != "deadzone")
            errs.append(f"{src}: [{where}] unknown key {key!r} (valid: {valid}"
                        f"{', [' + where + '.deadzone]' if isinstance(base, AxisParams) else ''})")
            ok = False
        elif not _number(value):
            errs.append(f"{src}: [{where}] {key} must be a finite number, got {value!r}")
            ok = False
        else:
            changes[key] = float(value)
    try:  # the values given are checked even when a key was unknown: all mistakes at once
        merged = replace(base, **changes)
    except ValueError as exc:
        errs.append(f"{src}: [{where}] {exc}")
        return None
    return merged if ok else None


def rig_from_doc(doc: Mapping[str, Any], src: str = "rig file",
                 base: RigParams | None = None) -> RigParams:
    """``base`` (default: the defaults) with what ``doc`` (a parsed rig file) names;
    raises :class:`RigFileError` with every mistake, one line each."""
    base = base or RigParams()
    errs: list[str] = []
    changes: dict[str, Any] = {}
    for key, value in doc.items():
        if key in _RIG_TABLES:
            part = _merge(src, key, getattr(base, key), value, errs)
            if part is not None:
                changes[key] = part
        elif key == "substeps_per_ms":
            if isinstance(value, bool) or not isinstance(value, int):
                errs.append(f"{src}: substeps_per_ms must be an integer, got {value!r}")
            else:
                changes[key] = value
        else:
            valid = ", ".join(f"[{t}]" for t in _RIG_TABLES)
            errs.append(f"{src}: unknown key or table {key!r} (valid: {valid}, substeps_per_ms)")
    if not errs:
        try:
            return replace(base, **changes)
        except ValueError as exc:
            errs.append(f"{src}: {exc}")
    raise RigFileError("\n".join(errs))


def load_rig(path: str | Path, base: RigParams | None = None) -> RigParams:
    """The rig parameters of a TOML file (``twinrig fit`` writes them; ``--rig``
    reads them): the defaults (or ``base``) with what the file names.
    A missing or invalid file, an unknown key or a bad value raise
    :class:`RigFileError` (a :class:`runtime.output.UserError`), all at once."""
    return rig_from_doc(read_toml(path, "rig parameters file", RigFileError), str(path), base)


def rig_doc(params: RigParams) -> dict[str, Any]:
    """Every settable field of ``params`` as the file's tables (plain floats)."""
    doc: dict[str, Any] = {"substeps_per_ms": params.substeps_per_ms}
    for name in _RIG_TABLES:
        part = getattr(params, name)
        table: dict[str, Any] = {}
        for f in fields(part):
            v = getattr(part, f.name)
            table[f.name] = ({g.name: float(getattr(v, g.name)) for g in fields(v)}
                             if isinstance(v, DeadZone) else float(v))
        doc[name] = table
    return doc


def dumps_rig(params: RigParams, header: str = "",
              notes: Mapping[str, str] | None = None) -> str:
    """The rig file's text: every field, ``header`` as comment lines at the top,
    ``notes["axis1.mass_kg"]`` (say) as a comment after that key's line."""
    notes = notes or {}
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    doc = rig_doc(params)
    lines.append(f"substeps_per_ms = {doc.pop('substeps_per_ms')}")

    def table(name: str, t: Mapping[str, Any]) -> None:
        lines.append(f"\n[{name}]")
        subs = []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((k, v))
                continue
            note = notes.get(f"{name}.{k}")
            lines.append(f"{k} = {v!r}" + (f"  # {note}" if note else ""))
        for k, v in subs:
            table(f"{name}.{k}", v)

    for name, t in doc.items():
        table(name, t)
    return "\n".join(lines) + "\n"


def dump_rig(params: RigParams, path: str | Path, header: str = "",
             notes: Mapping[str, str] | None = None) -> Path:
    """Write ``params`` as a rig file (every field; :func:`load_rig` reads it back
    equal). ``notes``: per ``"table.key"`` a comment on that line."""
    p = Path(path)
    p.write_text(dumps_rig(params, header, notes))
    return p
