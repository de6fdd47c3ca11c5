"""What the adapter tells its agent beyond the estimate: events, and who is flying the drone.

Why it exists: an autopilot may change mode on its own at any time (its failsafes, an RC pilot,
another ground station). The agent must learn that at once, with the mode and the time, so the
swarm can treat the drone as an obstacle and the operator can decide; silently dropping the
agent's setpoints afterwards (what a single "holding" flag did) is how a drone gets lost.

* `VehicleEvent`: one thing that happened, in order (every HEARTBEAT mode change, takeovers,
  re-entries, stalls of the adapter itself, link loss). `MavlinkVehicle.drain_events()` hands
  the new ones over once; `events()` keeps the last `MAX_EVENTS` for status pages.
* `Takeover`: set while the autopilot, not the adapter, decides where the drone goes; while set
  the estimate is `healthy = False` and formation setpoints are not forwarded (policy
  "wait_for_operator") or forwarded only to re-enter GUIDED/OFFBOARD (policy "reenter").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

EventKind = Literal[
    "mode_change",
    "takeover",
    "reentered",
    "reenter_refused",
    "mode_refused",
    "operator",
    "stall",
    "link_lost",
    "link_restored",
    "landed",
]
TakeoverPolicy = Literal["wait_for_operator", "reenter"]
MAX_EVENTS = 200


@dataclass(frozen=True)
class VehicleEvent:
    """One event, stamped with the adapter's clock (`time_s`) and, when known, the autopilot's
    own boot clock (`autopilot_time_s`, from the latest timestamped telemetry before it)."""

    time_s: float
    kind: EventKind
    text: str
    mode: str | None = None
    autopilot_time_s: float | None = None


@dataclass(frozen=True)
class Takeover:
    """The autopilot flies the drone on its own since `since_s` (adapter clock)."""

    since_s: float
    mode: str
    cause: str
    policy: TakeoverPolicy
    autopilot_time_s: float | None = None
    autopilot_text: str | None = None
    """The autopilot's latest STATUSTEXT before the takeover (e.g. ArduPilot's "GCS Failsafe")."""
