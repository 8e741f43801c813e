"""Controller parameter sets: the paper's values, and the ones tuned for this rig.

`paper`: every value as printed (Section 5.3): PI kp = 900 V/m, ki = 20 V/(m s);
MRADIC Gamma = 60 I, sigma0 = 50, M0 = 10, delta10/delta20; LADRC l_e = 20,
w_o = 20, b0 = 1.5; PID-SC kps = 80, kis = 5; no feedforward.

`tuned` (stated method, everything else as `paper`):
* LADRC-SC by bandwidth tuning: b0 is the actual input gain of the
  synchronisation loop, K1 + K2 from the identified models
  (`ladrc.sync_input_gain`, about 0.029 (m/s)/V here: with y in metres the
  paper's 1.5 is about 50 times too large: with it LADRC-SC is a slow,
  integral-heavy PI, equivalent kp ~ 12 V/m, ki ~ 92 V/(m s));
  l_e = 10 rad/s, just below the position loops' bandwidth kp K ~ 13 rad/s;
  w_o = 4 l_e = 40 rad/s (the usual 3-10 x). (u_e enters inside the position
  loops, so the b0/s model of the sync loop holds only above ~13 rad/s.)
* Velocity feedforward r'/K_i on each axis (`LawParams.feedforward`), K_i
  from the identified model, which removes the PI's ramp lag (~3 mm on the
  sine at kp = 900 V/m).
* PID-SC tuned by a bandwidth rule: kps = l_e / b0 (~340 V/m), kis =
  kps l_e / 4. This is weaker than the tuned LADRC-SC (as a linear controller
  a PI of ~851 V/m and ~6240 V/(m s), ``controller.ladrc.equivalent_pi``), so
  ``pid_gains = "ladrc"`` gives PID-SC those gains: equal strength. With the
  paper's kps = 80 V/m PID-SC barely acts on this rig (an extra row).
* MRADIC in the paper's stepped mode (Section 5.2: "the parameter convergence
  process is stepped ... to avoid frequent reversing of the proportional
  valve"): estimates adapt every tick but the inverse takes them only after
  the command kept its sign for 0.25 s. Continuous updating lets the
  estimates drift during the slow retraction of the slope profile, where the
  inverse chatters across the dead band.
* A hold band of 0.1 V on the inverse's input (`LawParams.hold_band_v`):
  |u| < 0.1 V is treated as u = 0, the valve centred (Eq. 29's own case),
  instead of jumping from one break-point to the other on every sign change
  of a noise-sized command. It costs at most 0.1 V / kp = 0.11 mm of
  position error and cuts valve reversals by 10-50x (sine: 27/116 -> 5/11;
  slope, LADRC-SC: 856/517 -> 74/104, seed 0).

Comparison variants on top of a set (`law_variant`, the same function for
`twinrig paper` in-process and for the controller process's
``[controller]`` keys, so both build the same law): PID-SC with the paper's
gains (``pid_gains = "paper"``), the adaptive law's update mode
(``mradic_update``) and the hold band (``hold_band_v``); ``"set"`` / a
negative band keep the set's own value.
"""

from __future__ import annotations

from dataclasses import replace
from typing import cast

from controller.ladrc import LADRCParams, equivalent_pi, sync_input_gain
from controller.law import LawParams
from controller.mradic import UpdateMode
from controller.pid_sync import PIDSyncParams
from paper.arx import PAPER_PERIOD_S
from paper.names import MRADIC_UPDATES, PARAM_SETS, PID_GAINS

TUNED_L_E = 10.0
TUNED_W_O_FACTOR = 4.0
TUNED_HOLD_BAND_V = 0.1


def law_base(name: str, theta1: tuple[float, ...], theta2: tuple[float, ...],
             period_s: float = PAPER_PERIOD_S) -> LawParams:
    """LawParams of a named set for the identified models, discrete at the control
    period ``period_s`` (sync/inverse filled per run)."""
    periodic = LawParams(period_s=period_s, theta_period_s=period_s)
    if name == "paper":
        return periodic
    if name == "tuned":
        b0 = sync_input_gain(theta1, theta2, period_s)
        base = replace(
            periodic,
            feedforward=True,
            hold_band_v=TUNED_HOLD_BAND_V,
            mradic=replace(LawParams().mradic, update_mode="stepped"),
            ladrc=LADRCParams(l_e=TUNED_L_E, w_o=TUNED_W_O_FACTOR * TUNED_L_E, b0=b0),
        )
        return pid_bandwidth_tuned(base)
    raise ValueError(f"parameter set must be one of {', '.join(PARAM_SETS)}; got {name!r}")


def pid_paper_gains(base: LawParams) -> LawParams:
    """The same parameters with PID-SC back at the paper's kps = 80, kis = 5."""
    return replace(base, pid=PIDSyncParams())


def pid_equal_to_ladrc(base: LawParams) -> LawParams:
    """PID-SC with the linear gains of the set's LADRC-SC: the PI that LADRC-SC
    is below its lag (``controller.ladrc.equivalent_pi``), equally strong."""
    kps, kis = equivalent_pi(base.ladrc, base.period_s)
    return replace(base, pid=PIDSyncParams(kps_v_m=kps, kis_v_ms=kis,
                                           u_limit_v=base.ladrc.u_limit_v))


def pid_bandwidth_tuned(base: LawParams) -> LawParams:
    """PID-SC with the LADRC's bandwidth (kps = l_e / b0, kis = kps l_e / 4)."""
    kps = base.ladrc.l_e / base.ladrc.b0
    return replace(base, pid=PIDSyncParams(kps_v_m=kps, kis_v_ms=kps * base.ladrc.l_e / 4.0))


def law_variant(
    name: str,
    theta1: tuple[float, ...],
    theta2: tuple[float, ...],
    *,
    pid_gains: str = "set",
    mradic_update: str = "set",
    hold_band_v: float = -1.0,
    period_s: float = PAPER_PERIOD_S,
) -> LawParams:
    """`law_base` of set ``name`` with the comparison variants applied.

    ``pid_gains``: ``"set"``, ``"paper"`` (kps = 80, kis = 5) or ``"ladrc"``
    (LADRC-SC's equivalent PI, :func:`pid_equal_to_ladrc`);
    ``mradic_update``: ``"set"``, ``"stepped"`` or ``"continuous"``;
    ``hold_band_v``: < 0 keeps the set's band, else the band in V (LawParams
    checks [0, 1)); ``period_s``: the control period (the models' too)."""
    if pid_gains not in PID_GAINS:
        raise ValueError(f"pid_gains must be one of {', '.join(PID_GAINS)}; got {pid_gains!r}")
    if mradic_update not in MRADIC_UPDATES:
        raise ValueError(
            f"mradic_update must be one of {', '.join(MRADIC_UPDATES)}; got {mradic_update!r}"
        )
    base = law_base(name, theta1, theta2, period_s)
    if mradic_update != "set":
        mode = cast(UpdateMode, mradic_update)  # "stepped" or "continuous", checked above
        base = replace(base, mradic=replace(base.mradic, update_mode=mode))
    if pid_gains == "paper":
        base = pid_paper_gains(base)
    elif pid_gains == "ladrc":
        base = pid_equal_to_ladrc(base)
    if hold_band_v >= 0.0:
        base = replace(base, hold_band_v=hold_band_v)
    return base
