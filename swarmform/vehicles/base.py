"""What the agent needs from a vehicle, whatever flies it (simulator, MAVLink autopilot).

Positions cross this boundary in the swarm's shared local ENU frame, in metres.
Frame conversions (NED, per-vehicle EKF origins) belong to the adapter behind it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from swarmform.runtime.clock import Clock

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleEstimate:
    """The vehicle's own estimate of where it is (mean and 2x2 horizontal covariance)."""

    position_m: FloatArray
    altitude_m: float
    covariance_m2: FloatArray
    armed: bool
    airborne: bool
    healthy: bool
    time_s: float


@dataclass(frozen=True)
class VehicleContext:
    """Everything a vehicle adapter may need from the agent that opens it."""

    agent_id: str
    clock: Clock
    initial_position_m: FloatArray
    altitude_m: float
    rate_hz: float
    seed: int = 0
    options: dict[str, object] = field(default_factory=dict)


class Vehicle(Protocol):
    """A vehicle the agent can fly. Every call is non-blocking."""

    def start(self) -> None: ...

    def poll(self, now_s: float) -> None:
        """Do periodic I/O work (read telemetry, send heartbeats)."""

    def estimate(self) -> VehicleEstimate | None:
        """The latest estimate, or None before the first one arrived."""

    def send_reference(self, position_m: FloatArray, altitude_m: float) -> None: ...

    def takeoff(self, altitude_m: float) -> None: ...

    def land(self) -> None: ...

    def hold(self) -> None: ...

    def close(self) -> None: ...


VehicleFactory = Callable[[str, VehicleContext], Vehicle]
