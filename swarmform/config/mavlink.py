"""Options of the MAVLink vehicle adapter (`swarmform.vehicles.mavlink`).

They are validated here once, from the config's `[mavlink]` table (or an agent's own), and reach
the adapter as `VehicleContext.options`, so the adapter never sees an unchecked value.

Identity defaults: the GCS-like pair 255/190 (MAV_COMP_ID_MISSIONPLANNER, HEARTBEAT type
MAV_TYPE_GCS), because a swarm agent normally runs off-board on a ground machine talking to SITL
or a telemetry radio; set 1/191 (MAV_COMP_ID_ONBOARD_COMPUTER) with
`heartbeat_type = "onboard_controller"` when the agent runs on a companion computer.

Failsafe policy (`reenter_on_failsafe`): when the autopilot changes mode without being asked
(its own failsafe, an RC pilot, a ground station), the adapter reports it and, by default, stops
formation flight for that drone and leaves the autopilot's choice in charge until the operator
acts (takeoff = resume, land, hold). `reenter_on_failsafe = true` instead re-enters
GUIDED/OFFBOARD when the autopilot allows it (never out of a landing); see
`swarmform.vehicles.mavlink.vehicle` and `agents/sitl/README.md`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class MavlinkConfig(BaseModel):
    """Validated, immutable options of one MAVLink vehicle link."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source_system: int = Field(255, ge=1, le=255, description="our MAVLink system id")
    source_component: int = Field(190, ge=1, le=255, description="our MAVLink component id")
    heartbeat_type: Literal["gcs", "onboard_controller"] = "gcs"
    target_system: int | None = Field(
        None, ge=1, le=255, description="autopilot system id; None = lock onto the first HEARTBEAT"
    )
    target_component: int = Field(1, ge=0, le=255, description="MAV_COMP_ID_AUTOPILOT1 = 1")
    baud: int = Field(57600, gt=0, description="serial baud when the URL does not carry one")

    heartbeat_rate_hz: float = Field(1.0, gt=0.0)
    link_lost_after_s: float = Field(2.0, gt=0.0)
    command_timeout_s: float = Field(1.5, gt=0.0)
    command_retries: int = Field(3, ge=0)
    max_messages_per_poll: int = Field(
        2000, ge=1, description="messages drained per service (PX4 streams ~130/s to us)"
    )

    origin_offset_m: tuple[float, float] | None = Field(
        None, description="(east, north) of this vehicle's EKF origin in the swarm frame"
    )
    swarm_origin_lat_deg: float | None = Field(None, ge=-90.0, le=90.0)
    swarm_origin_lon_deg: float | None = Field(None, ge=-180.0, le=180.0)

    min_position_sigma_m: float = Field(0.05, gt=0.0)
    unknown_position_sigma_m: float = Field(
        2.0, gt=0.0, description="σ used when no covariance, h_acc or eph is known"
    )

    signing_key: str | None = Field(
        None, description="64 hex chars (32-byte key) or a passphrase hashed with SHA-256"
    )

    takeoff_timeout_s: float = Field(60.0, gt=0.0)
    airborne_tolerance_m: float = Field(0.3, gt=0.0, description="altitude within this = reached")
    require_gps: bool = True
    skip_readiness_check: bool = Field(
        False, description="arm without waiting for readiness (tests/bench: exercise refusals)"
    )
    px4_stream_before_offboard_s: float = Field(
        1.2, ge=0.0, description="PX4 needs the setpoint stream for > 1 s before OFFBOARD"
    )
    offboard_attempts: int = Field(
        3,
        ge=1,
        description="OFFBOARD switches per take-off or resume: PX4 refuses one when our stream "
        "had a gap (a stalled host); each refusal streams again for "
        "px4_stream_before_offboard_s before the next, the last one is an error",
    )
    telemetry_rate_hz: float = Field(
        10.0, gt=0.0, description="requested LOCAL_POSITION_NED etc. rate (SET_MESSAGE_INTERVAL)"
    )
    setpoint_stream_rate_hz: float = Field(
        10.0, gt=2.0, description="rate of the adapter's own setpoint stream (PX4 needs > 2 Hz)"
    )
    io_thread: bool = Field(
        True,
        description="service the link (receive, heartbeat, setpoint stream) from a background "
        "thread at io_rate_hz, independent of the caller's poll(); False: only in poll() "
        "(deterministic tests on a manual clock)",
    )
    io_rate_hz: float = Field(20.0, gt=0.0, le=200.0, description="background service rate")
    autopilot_heartbeat_rate_hz: float = Field(
        5.0,
        gt=0.0,
        description="HEARTBEAT rate asked of the autopilot, so mode changes are seen sooner "
        "(ArduPilot honours it; PX4 1.17 refuses and stays at 1 Hz)",
    )
    velocity_feedforward: bool = Field(
        True,
        description="send the reference velocity with the position (type mask 3520); "
        "False: position only (3576), e.g. to measure the lag without it",
    )
    max_feedforward_m_s: float = Field(
        10.0, gt=0.0, description="feed-forward speeds above this are clamped (and counted)"
    )
    reference_hold_after_s: float = Field(
        0.5,
        gt=0.0,
        description="the stream extrapolates the last reference along its velocity for at most "
        "this long, then holds there (a stalled planner must not drag the drone along)",
    )
    stall_after_s: float = Field(
        0.5, gt=0.0, description="a service gap longer than this is reported as a stall"
    )
    px4_offboard_loss_s: float = Field(
        1.0,
        gt=0.0,
        description="the vehicle's COM_OF_LOSS_T: a gap in our PX4 setpoint stream longer than "
        "this means PX4 left OFFBOARD, even before its HEARTBEAT says so",
    )
    reenter_on_failsafe: bool = Field(
        False,
        description="re-enter GUIDED/OFFBOARD after an unrequested mode change when the "
        "autopilot allows it (default: stop formation flight and wait for the operator)",
    )
    reenter_interval_s: float = Field(2.0, gt=0.0, description="between re-entry attempts")
    reenter_attempts: int = Field(3, ge=1, description="re-entry attempts per takeover")

    @model_validator(mode="after")
    def _origin_pair(self) -> MavlinkConfig:
        if (self.swarm_origin_lat_deg is None) != (self.swarm_origin_lon_deg is None):
            raise ValueError("swarm_origin_lat_deg and swarm_origin_lon_deg go together")
        return self
