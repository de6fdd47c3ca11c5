"""MAVLink vehicles (ArduCopter, PX4) behind the `Vehicle` protocol.

`open_mavlink(url, ctx)` is the factory the vehicle registry uses for the URL schemes in
`SCHEMES`; options come from `ctx.options`, validated into `MavlinkConfig`.
"""

from __future__ import annotations

from swarmform.config.mavlink import MavlinkConfig
from swarmform.vehicles.base import Vehicle, VehicleContext
from swarmform.vehicles.mavlink.commands import VehicleCommandError
from swarmform.vehicles.mavlink.link import SCHEMES, TYPE_MASK_POSITION_ONLY, parse_url
from swarmform.vehicles.mavlink.vehicle import PHASES, MavlinkVehicle

__all__ = [
    "PHASES",
    "SCHEMES",
    "TYPE_MASK_POSITION_ONLY",
    "MavlinkConfig",
    "MavlinkVehicle",
    "VehicleCommandError",
    "open_mavlink",
    "open_mavlink_vehicle",
]


def open_mavlink_vehicle(url: str, ctx: VehicleContext) -> MavlinkVehicle:
    """Like `open_mavlink` but typed as the concrete class (status, counters, phase)."""
    return MavlinkVehicle(parse_url(url), ctx, MavlinkConfig.model_validate(ctx.options))


def open_mavlink(url: str, ctx: VehicleContext) -> Vehicle:
    """Build (not start) a MAVLink vehicle for `url` (udpin:/udpout:/udp:/tcp:/serial:)."""
    return open_mavlink_vehicle(url, ctx)
