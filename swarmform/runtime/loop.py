"""Fixed-rate loop bookkeeping: ticks, deadline misses, jitter."""

from __future__ import annotations

from collections import deque


class TickStats:
    """Counts ticks and missed deadlines and keeps a window of start-time jitter.

    Jitter is how late a tick started relative to its schedule; a tick that overran its
    period makes the loop skip the slots it ran into, each counted in `missed`.
    """

    def __init__(self, period_s: float, window: int = 1200) -> None:
        self.period_s = period_s
        self.ticks = 0
        self.missed = 0
        self._lateness_s: deque[float] = deque(maxlen=window)

    def record(self, started_s: float, scheduled_s: float) -> None:
        self.ticks += 1
        self._lateness_s.append(max(0.0, started_s - scheduled_s))

    def jitter_p99_s(self) -> float:
        if not self._lateness_s:
            return 0.0
        ordered = sorted(self._lateness_s)
        return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]

    def missed_fraction(self) -> float:
        total = self.ticks + self.missed
        return self.missed / total if total else 0.0
