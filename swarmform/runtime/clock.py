"""Injectable clocks.

Logic never reads the system time directly: it is handed a `Clock`. The agent
process uses `WallClock`; the simulator and tests use `ManualClock`, which makes
runs deterministic and lets them go much faster than real time.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic time source in seconds that can also wait."""

    def now_s(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...


class WallClock:
    """The host's monotonic clock; `sleep_until` really sleeps."""

    def now_s(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        remaining_s = t_s - time.monotonic()
        if remaining_s > 0.0:
            time.sleep(remaining_s)


class ManualClock:
    """A clock that only moves when told to; `sleep_until` jumps ahead instantly."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = float(start_s)

    def now_s(self) -> float:
        return self._now_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0.0:
            raise ValueError(f"a clock cannot go backwards (dt_s={dt_s})")
        self._now_s += dt_s

    def sleep_until(self, t_s: float) -> None:
        self._now_s = max(self._now_s, float(t_s))
