"""Vehicle adapters, chosen from a registry keyed by URL scheme."""

from __future__ import annotations

from swarmform.vehicles.base import Vehicle, VehicleContext, VehicleEstimate, VehicleFactory
from swarmform.vehicles.sim import SimVehicle

MAVLINK_SCHEMES = ("udpin", "udpout", "udp", "tcp", "serial")


def _open_sim(url: str, ctx: VehicleContext) -> Vehicle:
    covariance_at = ctx.options.get("covariance_at")
    if not callable(covariance_at):
        raise ValueError("sim:// needs a covariance schedule in ctx.options['covariance_at']")
    return SimVehicle(
        initial_position_m=ctx.initial_position_m,
        altitude_m=ctx.altitude_m,
        covariance_at=covariance_at,
        seed=ctx.seed,
        speed_max_m_s=float(ctx.options.get("speed_max_m_s", 4.0)),  # type: ignore[arg-type]
        tracking_time_constant_s=float(ctx.options.get("tracking_time_constant_s", 0.3)),  # type: ignore[arg-type]
        estimate_noise=bool(ctx.options.get("estimate_noise", True)),
        start_s=ctx.clock.now_s(),
        airborne=bool(ctx.options.get("airborne", True)),
    )


def _open_mavlink(url: str, ctx: VehicleContext) -> Vehicle:
    from swarmform.vehicles.mavlink import open_mavlink

    return open_mavlink(url, ctx)


def registry() -> dict[str, VehicleFactory]:
    factories: dict[str, VehicleFactory] = {"sim": _open_sim}
    for scheme in MAVLINK_SCHEMES:
        factories[scheme] = _open_mavlink
    return factories


def open_vehicle(url: str, ctx: VehicleContext) -> Vehicle:
    """Open the vehicle a URL names: `sim://`, or a pymavlink connection string."""
    scheme = url.split(":", 1)[0]
    factory = registry().get(scheme)
    if factory is None:
        raise ValueError(f"unknown vehicle URL {url!r}: use sim:// or one of {MAVLINK_SCHEMES}")
    return factory(url, ctx)


__all__ = ["SimVehicle", "Vehicle", "VehicleContext", "VehicleEstimate", "open_vehicle", "registry"]
