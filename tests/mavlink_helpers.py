"""Shared by the MAVLink tests (simvehicle and real SITL): drive an adapter until a condition."""

from __future__ import annotations

from collections.abc import Callable

from swarmform.runtime.clock import WallClock
from swarmform.vehicles.mavlink import MavlinkVehicle


def spin(
    vehicle: MavlinkVehicle,
    clock: WallClock,
    until: Callable[[], bool],
    timeout_s: float,
    each: Callable[[], None] | None = None,
    poll_period_s: float = 0.02,
) -> None:
    """Poll the adapter (and run `each`) until `until()` holds; fail with its status on timeout."""
    deadline = clock.now_s() + timeout_s
    while clock.now_s() < deadline:
        vehicle.poll(clock.now_s())
        if each is not None:
            each()
        if until():
            return
        clock.sleep_until(clock.now_s() + poll_period_s)
    raise AssertionError(f"timed out: {vehicle.status()} {vehicle.counters()} {vehicle.warnings()}")
