"""A deadline-driven periodic loop with jitter statistics (no bus; used by the service and tools/)."""

from __future__ import annotations

import time
from collections import deque


def percentile(values, q: float) -> float:
    """q in 0..100 of a sequence (nearest rank); nan when empty."""
    return percentile_sorted(sorted(values), q)


def percentile_sorted(v, q: float) -> float:
    """`percentile` of an already sorted sequence (several quantiles of one list: one sort)."""
    if not v:
        return float("nan")
    k = min(len(v) - 1, max(0, int(round(q / 100.0 * (len(v) - 1)))))
    return v[k]


class DeadlineLoop:
    """Absolute deadlines t0 + k*period; sleeps until the next one.

    When a wake-up is later than a whole period, the missed deadlines are skipped
    (not caught up in a burst) and counted in `misses`. `periods` keeps the last
    `window` measured periods (s) for jitter figures.
    """

    def __init__(self, hz: float, clock=time.monotonic, sleep=time.sleep, window: int = 4096):
        self.period = 1.0 / hz
        self.clock, self.sleep = clock, sleep
        self.next = clock() + self.period
        self.misses = 0
        self.ticks = 0
        self.periods: deque[float] = deque(maxlen=window)
        self.lateness: deque[float] = deque(maxlen=window)
        self._last_wake: float | None = None

    def wait(self) -> float:
        """Sleep until the next deadline; returns the wake-up time (clock seconds)."""
        delay = self.next - self.clock()
        if delay > 0:
            self.sleep(delay)
        now = self.clock()
        late = now - self.next
        self.lateness.append(late)
        if late >= self.period:
            skipped = int(late // self.period)
            self.misses += skipped
            self.next += skipped * self.period
        self.next += self.period
        if self._last_wake is not None:
            self.periods.append(now - self._last_wake)
        self._last_wake = now
        self.ticks += 1
        return now

    def jitter(self) -> dict:
        """Period jitter |period - nominal| and wake-up lateness, in ms (p50, p99, max)."""
        per = self.period
        dev = sorted([abs(p - per) * 1e3 for p in self.periods])  # one sort per list: this runs in the status
        late = sorted([x * 1e3 for x in self.lateness])
        return {
            "period_jitter_p50_ms": percentile_sorted(dev, 50), "period_jitter_p99_ms": percentile_sorted(dev, 99),
            "period_jitter_max_ms": dev[-1] if dev else float("nan"),
            "lateness_p50_ms": percentile_sorted(late, 50), "lateness_p99_ms": percentile_sorted(late, 99),
            "deadline_misses": self.misses, "ticks": self.ticks,
        }
