"""Message rate statistics over a sliding window of arrival times (what `kin hz` prints).

Pure Python, no rclpy: the subscriber feeds arrival times in, the display formats what comes
out. Same statistics and output as `ros2 topic hz`: rate = 1 / mean period, min/max/std dev of
the periods, window = number of messages the periods were taken from.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class RateStats:
    rate: float  # Hz, 1 / mean period
    min_s: float
    max_s: float
    std_s: float  # population standard deviation of the periods
    window: int  # messages in the window (periods + 1)


class RateMonitor:
    """Keeps the last `window` periods between arrivals."""

    def __init__(self, window: int = 100):
        if window < 1:
            raise ValueError(f"window: got {window!r}; allowed: an integer >= 1")
        self._periods: deque[float] = deque(maxlen=window)
        self._last: float | None = None
        self.count = 0  # messages seen since the last reset
        self._reported = 0

    def tick(self, t: float) -> None:
        """Record one arrival at time t (seconds, monotonic)."""
        if self._last is not None and t < self._last:
            # A clock jumped back (sim time reset): periods across the jump are meaningless.
            self.reset()
        if self._last is not None:
            self._periods.append(t - self._last)
        self._last = t
        self.count += 1

    def reset(self) -> None:
        self._periods.clear()
        self._last = None
        self.count = self._reported = 0

    def stats(self) -> RateStats | None:
        """Statistics over the window; None until two messages have arrived."""
        n = len(self._periods)
        if n == 0:
            return None
        mean = math.fsum(self._periods) / n
        if mean <= 0.0:
            return None  # all arrivals at one instant: no rate
        var = math.fsum((p - mean) ** 2 for p in self._periods) / n
        return RateStats(rate=1.0 / mean, min_s=min(self._periods), max_s=max(self._periods),
                         std_s=math.sqrt(var), window=n + 1)

    def new_stats(self) -> RateStats | None:
        """stats() if a message arrived since the last call, else None (nothing new to print)."""
        if self.count == self._reported:
            return None
        self._reported = self.count
        return self.stats()


def format_stats(s: RateStats) -> str:
    return (f"average rate: {s.rate:.3f}\n"
            f"\tmin: {s.min_s:.3f}s max: {s.max_s:.3f}s std dev: {s.std_s:.5f}s window: {s.window}")
