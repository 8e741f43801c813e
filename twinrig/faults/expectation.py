"""What a fault scenario expects of a run (one ``[[expect]]`` table), and the
one-line error of a bad scenario file."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from runtime.output import UserError


class ScenarioError(UserError):
    """A bad scenario file; the message names the file, the entry and the key."""


def _show(v: Any) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


@dataclass(frozen=True)
class Expectation:
    measure: str
    max: float | None = None
    min: float | None = None
    equals: Any = None
    window_s: tuple[float, float] | None = None
    #: an alarm name, or several joined by " or " (the first of them that latches)
    alarm: str | None = None
    axis: int | None = None
    #: a pressure threshold, bar (``supply_vented_ms``)
    bar: float | None = None
    #: the scenario ran as intended (the fault was applied), not a pass criterion: unmet,
    #: the scenario is INVALID rather than failed
    precondition: bool = False

    def alarms(self) -> tuple[str, ...]:
        """The alarm names of ``alarm`` (one, or the several that race)."""
        return tuple(self.alarm.split(" or ")) if self.alarm else ()

    def text(self) -> str:
        """What is expected, for the matrix (e.g. ``alarm_ms(HEARTBEAT_CONTROLLER) <= 500``)."""
        what = self.measure
        args = [a for a in (self.alarm, None if self.axis is None else f"axis {self.axis}",
                            None if self.bar is None else f"{self.bar:g} bar") if a]
        if self.window_s is not None:
            args.append(f"{self.window_s[0]:g}-{self.window_s[1]:g} s")
        if args:
            what += f"({', '.join(args)})"
        parts = []
        if self.equals is not None:
            parts.append(f"== {_show(self.equals)}")
        if self.min is not None:
            parts.append(f">= {self.min:g}")
        if self.max is not None:
            parts.append(f"<= {self.max:g}")
        return f"{what} {' and '.join(parts)}"
