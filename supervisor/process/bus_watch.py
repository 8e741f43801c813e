"""The control loop's timing health as a third node on the bus sees it.

The supervisor receives the controller's commands (DAC_CMD_AXn, TICK_LO =
the period they answer) and the emulator's samples (ADC_AXn, TICK_LO = the
last command applied), each stamped with its arrival time by the transport
(``can.Message.timestamp``). From those, per axis 1 (axis 2 runs on the same
grid), over a sliding window:

* ``round_trip``: a command's arrival to the arrival of the first sample
  echoing its TICK_LO (command -> emulator -> sample, as the controller's
  own round trip, seen from here);
* ``sensor_age``: a command's arrival minus the arrival of the newest sample
  before it (how old the sample the controller acted on was, at most);
* ``cadence``: |gap between commands - control period| (the controller's
  tick lateness plus the bus's jitter: what an operator can see without the
  controller's clock);
* ``missed``: periods the TICK_LO sequence skipped (wrap-aware), counted;
* ``load``: the traffic of the last second in worst-case stuffed bits
  (``bus.load.frame_bits_worst_case``), frames the supervisor sent included
  (a bus does not receive its own), as a share of the bit rate.

The controller's own figures (from its timerfd) are in its metrics.json.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

import can

from bus.load import DEFAULT_BITRATE, frame_bits_worst_case

NAN = math.nan


def percentiles(values: Iterable[float]) -> dict[str, float]:
    """p50, p99 and max of ``values`` (NaN each when empty)."""
    v = sorted(values)
    if not v:
        return {"p50": NAN, "p99": NAN, "max": NAN}
    n = len(v)
    return {"p50": v[(n - 1) // 2], "p99": v[min(n - 1, math.ceil(0.99 * n) - 1)], "max": v[-1]}


class BusWatch:
    def __init__(self, period_s: float, *, window: int = 400, bitrate: int = DEFAULT_BITRATE,
                 load_window_s: float = 1.0) -> None:
        self.period_s = period_s
        self.bitrate = bitrate
        self.load_window_s = load_window_s
        self.round_trip: deque[float] = deque(maxlen=window)
        self.sensor_age: deque[float] = deque(maxlen=window)
        self.cadence: deque[float] = deque(maxlen=window)
        self.missed = 0
        self._cmd_at: dict[int, float] = {}  # TICK_LO -> arrival, awaiting its echo
        self._last_cmd: tuple[int, float] | None = None
        self._last_sample_t = NAN
        self._bits: deque[tuple[float, int]] = deque()
        self._bits_sum = 0

    def frame(self, msg: can.Message, t: float) -> None:
        """Any frame on the bus (received or sent) at ``t``: its bits count towards the load."""
        bits = frame_bits_worst_case(min(8, msg.dlc), msg.is_extended_id)
        self._bits.append((t, bits))
        self._bits_sum += bits
        while self._bits and self._bits[0][0] < t - self.load_window_s:
            self._bits_sum -= self._bits.popleft()[1]

    def command(self, tick_lo: int, t_s: float) -> None:
        """DAC_CMD_AX1 that answers period ``tick_lo``, arrived at ``t_s``."""
        if self._last_cmd is not None:
            last_tick, last_t = self._last_cmd
            steps = (tick_lo - last_tick) % 65536
            if steps == 0 or steps > 32768:  # a duplicate or an older one: not a period
                return
            self.missed += steps - 1
            self.cadence.append(abs((t_s - last_t) / steps - self.period_s))
        self._last_cmd = (tick_lo, t_s)
        if math.isfinite(self._last_sample_t):
            self.sensor_age.append(max(0.0, t_s - self._last_sample_t))
        self._cmd_at[tick_lo] = t_s
        if len(self._cmd_at) > 64:  # never echoed (a lost sample): forget the oldest
            del self._cmd_at[next(iter(self._cmd_at))]

    def sample(self, tick_lo: int, t_s: float) -> None:
        """ADC_AX1 echoing command ``tick_lo``, arrived at ``t_s``."""
        self._last_sample_t = t_s
        sent = self._cmd_at.pop(tick_lo, None)
        if sent is not None and t_s >= sent:
            self.round_trip.append(t_s - sent)

    def load(self, now_s: float) -> float:
        """Share of the bit rate used in the last ``load_window_s`` (0..1)."""
        while self._bits and self._bits[0][0] < now_s - self.load_window_s:
            self._bits_sum -= self._bits.popleft()[1]
        return self._bits_sum / (self.bitrate * self.load_window_s)

    def summary(self, now_s: float) -> dict[str, object]:
        return {"round_trip_s": percentiles(self.round_trip),
                "sensor_age_s": percentiles(self.sensor_age),
                "cadence_s": percentiles(self.cadence),
                "missed_periods": self.missed,
                "bus_load": self.load(now_s)}
