"""Baseline synchronisation controllers for paper Section 5.3.

* PID-SC: a PI on the synchronisation error y_e = y1 - y2 (m),
  u_e = kps (0 - y_e) + kis * integral(0 - y_e), kps = 80 V/m,
  kis = 5 V/(m s), clamped to +-u_limit_v with the conditional-integration
  anti-windup of ``controller.pi`` (same backward-Euler discretisation).
* W-SC: no synchronisation controller, u_e = 0.

Sign convention as in ``controller.ladrc``: u_e is added to axis 1 and
subtracted from axis 2, so y_e > 0 (axis 1 ahead) gives u_e < 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from controller.pi import PI, PIParams
from paper.checks import require_positive


class SyncController(Protocol):
    def step(self, y_e_m: float, dt_s: float) -> float: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class PIDSyncParams:
    kps_v_m: float = 80.0
    kis_v_ms: float = 5.0
    u_limit_v: float = 3.0

    def __post_init__(self) -> None:
        for name in ("kps_v_m", "kis_v_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        require_positive("u_limit_v", self.u_limit_v)


class PIDSync:
    """PID-SC: PI on -y_e with clamp and anti-windup."""

    def __init__(self, params: PIDSyncParams | None = None) -> None:
        self.params = params if params is not None else PIDSyncParams()
        self._pi = PI(
            PIParams(
                kp_v_m=self.params.kps_v_m,
                ki_v_ms=self.params.kis_v_ms,
                u_max_v=self.params.u_limit_v,
            )
        )

    def reset(self) -> None:
        self._pi.reset()

    @property
    def integral_v(self) -> float:
        return self._pi.state.integral_v

    def step(self, y_e_m: float, dt_s: float) -> float:
        return self._pi.step(0.0 - y_e_m, dt_s)


class NoSync:
    """W-SC: u_e = 0."""

    def reset(self) -> None:
        pass

    def step(self, y_e_m: float, dt_s: float) -> float:
        return 0.0
