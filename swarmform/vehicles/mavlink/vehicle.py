"""`MavlinkVehicle`: the `Vehicle` protocol over a MAVLink 2 link to ArduCopter or PX4.

Servicing. All link work (drain received messages in arrival order, send our HEARTBEAT, resend
unacknowledged commands, advance the flight sequence, stream setpoints) is one routine,
`_service(now_s)`, run under one lock by a background thread at `io_rate_hz` (`io_thread`)
*and* by every `poll(now_s)`. So the setpoint stream and the failsafe detection do not depend
on the caller's tick: a planner tick that is late by a second does not trip PX4's offboard-loss
failsafe (it needs setpoints at > 2 Hz; COM_OF_LOSS_T = 1 s). Time comes from
`VehicleContext.clock` only. The public calls (`takeoff`, `land`, `hold`) only *request*;
progress is visible as `phase`:

    connecting → waiting_ready → ready → [streaming →] setting_mode → arming → taking_off
    → airborne ⇄ holding → landing → landed;   failsafe (the autopilot took over) and
    error (see `last_error`) from anywhere

* PX4 (`streaming`): OFFBOARD is requested after `px4_stream_before_offboard_s` of setpoints
  with no gap of `PX4_STREAM_GAP_S` (a gap, e.g. a host stalled by load, restarts the count, as
  PX4's own does); a refused switch streams again and retries, up to `offboard_attempts`
  switches (counter `mode_refusals`, event `mode_refused`), then it is an error.
* `takeoff(alt)` from ready/landed/error starts the sequence (queued while waiting_ready); from
  airborne/holding/failsafe it re-enters GUIDED/OFFBOARD without re-arming ("resume").
* `airborne` means: mode is GUIDED/OFFBOARD, armed, and the altitude is within
  `airborne_tolerance_m` of the requested one. From then on `send_reference` is forwarded.
* `hold()` freezes the vehicle where it is (ArduPilot: setpoint at the current position, or
  DO_SET_MODE GUIDED while the take-off sequence has not reached it; PX4: AUTO_LOITER) until
  the next `takeoff()` or `send_reference()`: the agent node sends no reference while it
  holds, so one arriving means `activate`/`resume`, and an airborne vehicle follows it again
  (ArduPilot at once, PX4 after re-entering OFFBOARD); during a takeover it is ignored.

Failsafes are seen, reported and never absorbed. Every HEARTBEAT is processed in arrival order
and every change of its mode is an event (`drain_events()`). A change the adapter did not ask
for while it flies the drone (taking_off, airborne, holding, landing, armed) — the autopilot's
failsafe, an RC pilot, a ground station — starts a `Takeover` at once: a warning with time and
mode, the counter `takeovers`, a log line, `estimate().healthy = False` (neighbours then avoid
the drone as an obstacle) and phase `failsafe`. PX4 also takes over when our own setpoint
stream had a gap longer than its COM_OF_LOSS_T (`px4_offboard_loss_s`), e.g. after the whole
process was stopped, before its 1 Hz HEARTBEAT says so. The policy then:

* default ("wait_for_operator"): formation setpoints are no longer forwarded and nothing is
  streamed, so the autopilot's own choice stays in charge (ArduPilot ignores setpoints outside
  GUIDED; PX4 would otherwise drop its failsafe and re-enter OFFBOARD as soon as setpoints
  resume). Why this is the safe default: the adapter cannot tell a stall of its own from a
  low battery, a geofence or a pilot on the sticks, and the autopilot's failsafe is what its
  owner configured for all of them; both autopilots' RTL heads home at or above the formation's
  altitude. The operator then decides: `takeoff()` resumes formation flight, `land()` lands
  here (both override the autopilot's choice on purpose); `hold()` is ignored, because an agent
  that stops calls it too (the agent node itself never calls it during a takeover: it reads
  `takeover()`, the `Vehicle` protocol's view of it, and enters `Mode.TAKEOVER`).
* `reenter_on_failsafe = true` ("reenter"): the formation reference keeps being streamed and
  DO_SET_MODE(GUIDED/OFFBOARD) is sent every `reenter_interval_s` (PX4: after the first
  interval, it usually re-enters by itself), at most `reenter_attempts` times, never out of a
  landing mode; the HEARTBEAT back in GUIDED/OFFBOARD ends the takeover.

Estimate: `airborne` = in the air (EXTENDED_SYS_STATE, else the altitude) and out of the take-off
sequence, i.e. following `send_reference` (a climb, also a resume's, reports False, as the sim
vehicle does). Position from LOCAL_POSITION_NED (or ODOMETRY), mapped to the swarm ENU frame by
`frames.py`; covariance by the rule in `covariance.py` (ODOMETRY → GPS_RAW_INT.h_acc → eph →
floor); with `require_gps` there is no estimate before the first GPS_RAW_INT or ODOMETRY (how
good the position is is not known yet). `healthy` = autopilot HEARTBEAT newer than
`link_lost_after_s`, position fresh and no takeover. Origin offset: config `origin_offset_m`,
else HOME_POSITION (or GLOBAL_POSITION_INT with LOCAL_POSITION_NED) against the swarm origin
lat/lon, else — fallback — the agent's configured `initial_position_m` minus the first local
position.

Setpoints: SET_POSITION_TARGET_LOCAL_NED with position and, when the caller gives one, the
velocity feed-forward (ENU → NED here, type mask 3520), else position only (3576); the stream
re-sends the latest one extrapolated as `setpoints.py` describes.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarmform.config.mavlink import MavlinkConfig
from swarmform.runtime.loop import run_periodic
from swarmform.vehicles.base import FloatArray, VehicleContext, VehicleEstimate
from swarmform.vehicles.mavlink.commands import CommandOutcome, CommandTracker, Params
from swarmform.vehicles.mavlink.covariance import position_covariance_m2
from swarmform.vehicles.mavlink.events import (
    MAX_EVENTS,
    EventKind,
    Takeover,
    TakeoverPolicy,
    VehicleEvent,
)
from swarmform.vehicles.mavlink.flavours import FLAVOURS, Flavour, Telemetry
from swarmform.vehicles.mavlink.frames import FrameTransform, origin_offset_from_fix
from swarmform.vehicles.mavlink.link import (
    TYPE_MASK_POSITION_ONLY,
    TYPE_MASK_POSITION_VELOCITY,
    LinkAddress,
    open_connection,
    setup_signing,
    signing_key_bytes,
)
from swarmform.vehicles.mavlink.setpoints import LocalSetpoint, Reference

LOG = logging.getLogger("swarmform.vehicles.mavlink")

PHASES: tuple[str, ...] = (
    "connecting",
    "waiting_ready",
    "ready",
    "streaming",
    "setting_mode",
    "arming",
    "taking_off",
    "airborne",
    "holding",
    "failsafe",
    "landing",
    "landed",
    "error",
)
PX4_STREAM_GAP_S = 0.5
"""A gap this long breaks the > 2 Hz setpoint stream PX4 wants before OFFBOARD."""
SEQUENCE_PHASES = frozenset({"streaming", "setting_mode", "arming", "taking_off"})
CONTROLLED_PHASES = frozenset({"taking_off", "airborne", "holding", "landing"})
"""Phases in which the adapter decides the mode: a change it did not ask for is a takeover."""
RESUMABLE_PHASES = frozenset({"ready", "landed", "error", "airborne", "holding", "failsafe"})
AIRBORNE_LANDED_STATES = frozenset(
    {
        mavlink2.MAV_LANDED_STATE_IN_AIR,
        mavlink2.MAV_LANDED_STATE_TAKEOFF,
        mavlink2.MAV_LANDED_STATE_LANDING,
    }
)
MAX_WARNINGS = 20
STREAM_REQUEST_AFTER_S: tuple[float, ...] = (0.0, 2.0, 5.0)
"""When (after the first autopilot HEARTBEAT) to (re)send the SET_MESSAGE_INTERVAL requests."""
SLOW_MESSAGES: tuple[int, ...] = (
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
)
FAST_MESSAGES: tuple[int, ...] = (
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
)
UNUSED_MESSAGES: tuple[int, ...] = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR,
)
"""Streams PX4's onboard link sends unasked (about 220 of its ~350 messages/s) that the adapter
does not read: switched off (interval −1), so a stalled agent finds a short queue. ArduPilot
sends only what a link asked for; it may refuse the request, which is harmless."""
RTT_MATCH_WINDOW = 512
STATUSTEXT_FRESH_S = 3.0
"""A STATUSTEXT this recent is quoted as the autopilot's reason for a takeover."""
IO_ERROR_REPORT_EVERY_S = 5.0

ConnectionFactory = Callable[[LinkAddress, MavlinkConfig], Any]


def _open_link(address: LinkAddress, cfg: MavlinkConfig) -> Any:
    return open_connection(
        address,
        source_system=cfg.source_system,
        source_component=cfg.source_component,
        baud=cfg.baud,
    )


class MavlinkVehicle:
    """One autopilot over one MAVLink link; see the module docstring for the behaviour."""

    requires_takeoff = True
    """The vehicle starts on the ground: formation flight begins after `takeoff()`."""

    def __init__(
        self,
        address: LinkAddress,
        ctx: VehicleContext,
        config: MavlinkConfig,
        connect: ConnectionFactory = _open_link,
    ) -> None:
        self._address = address
        self._ctx = ctx
        self._cfg = config
        self._connect = connect
        self._conn: Any = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._start_s = ctx.clock.now_s()
        self._counters: dict[str, int] = {
            "received": 0,
            "bad_data": 0,
            "unknown": 0,
            "unsigned_refused": 0,
            "other_system": 0,
            "sent_setpoints": 0,
            "streamed_setpoints": 0,
            "sent_heartbeats": 0,
            "sent_commands": 0,
            "command_retries": 0,
            "setpoints_dropped": 0,
            "bad_references": 0,
            "feedforward_clamped": 0,
            "link_lost_events": 0,
            "mode_changes": 0,
            "takeovers": 0,
            "reentries": 0,
            "mode_refusals": 0,
            "stalls": 0,
            "io_errors": 0,
        }
        self._refused = [0]
        self._flavour: Flavour | None = None
        self._target_system = config.target_system
        self._tel = Telemetry()
        self._mode_seen = False
        self.phase = "connecting"
        self.last_error: str | None = None
        self._warnings: deque[str] = deque(maxlen=MAX_WARNINGS)
        self._events: deque[VehicleEvent] = deque(maxlen=MAX_EVENTS)
        self._new_events: list[VehicleEvent] = []
        self._tracker = CommandTracker(
            self._send_command,
            timeout_s=config.command_timeout_s,
            retries=config.command_retries,
            autopilot_name=lambda: self._flavour.display_name if self._flavour else "autopilot",
            hint=self._hint,
        )
        self._next_heartbeat_s = self._start_s
        self._last_heartbeat_rx_s: float | None = None
        self._link_alive = False
        self._local_ned: tuple[float, float, float] | None = None
        self._local_rx_s: float | None = None
        self._autopilot_time_s: float | None = None
        self._odometry_cov: list[float] | None = None
        self._odometry_rx_s: float | None = None
        self._gps_h_acc_mm: int | None = None
        self._gps_eph_cm: int | None = None
        self._global_fix: tuple[float, float, float] | None = None  # lat, lon, rx time
        self._landed_state: int | None = None
        self._landed_state_rx_s: float | None = None
        self._statustext_rx_s: float | None = None
        self._frames: FrameTransform | None = (
            FrameTransform(np.asarray(config.origin_offset_m, dtype=np.float64))
            if config.origin_offset_m is not None
            else None
        )
        self._target_alt_m = float(ctx.altitude_m)
        self._stream_target: tuple[float, float, float] | None = None  # take-off target, NED
        self._stream_since_s: float | None = None
        self._mode_attempts = 0  # OFFBOARD switches of this take-off / resume (PX4)
        self._reference: Reference | None = None  # what the stream sends once airborne
        self._next_stream_s = 0.0
        self._last_setpoint_tx_s: float | None = None
        self._last_service_s: float | None = None
        self._requested_mode: int | None = None
        self._takeover: Takeover | None = None
        self._reenter_policy = config.reenter_on_failsafe
        self._reenter_tries = 0
        self._next_reenter_s = 0.0
        self._takeoff_requested = False
        self._phase_since_s = self._start_s
        self._sent_ms: OrderedDict[int, float] = OrderedDict()
        self._rtt_s: deque[float] = deque(maxlen=4096)
        self._last_io_error_s = -math.inf
        self.covariance_source = "unknown"
        self._stream_requests: list[float] = []

    # ----------------------------------------------------------------- Vehicle protocol
    def start(self) -> None:
        """Open the link, send a first HEARTBEAT (so `udpout:` peers learn our address) and
        start the service thread."""
        cfg = self._cfg
        with self._lock:
            self._conn = self._connect(self._address, cfg)
            if cfg.signing_key is not None:
                setup_signing(self._conn, signing_key_bytes(cfg.signing_key), self._refused)
            self._send_heartbeat(self._ctx.clock.now_s())
        if cfg.io_thread and self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(
                target=run_periodic,
                args=(self._ctx.clock, 1.0 / cfg.io_rate_hz, self._service_guarded, self._stop),
                name=f"mavlink-{self._ctx.agent_id}",
                daemon=True,
            )
            self._thread.start()

    def poll(self, now_s: float) -> None:
        """Service the link now (the background thread does the same at `io_rate_hz`)."""
        self._service_guarded(now_s)

    def estimate(self) -> VehicleEstimate | None:
        with self._lock:
            return self._estimate_locked()

    def send_reference(
        self,
        position_m: FloatArray,
        altitude_m: float,
        velocity_m_s: FloatArray | None = None,
    ) -> None:
        """Forward a swarm-frame reference (and its ENU velocity feed-forward, m/s).

        Forwarded at once and then streamed (extrapolated, `setpoints.py`) while airborne, and
        during a takeover with the "reenter" policy. One while holding in the air resumes
        formation flight (`_resume_after_hold`). Dropped (counted `setpoints_dropped`)
        before the origin is known, during the take-off sequence (the adapter streams its own
        target then), landing, landed or during a "wait_for_operator" takeover. Non-finite
        input is dropped and counted (`bad_references`).
        """
        position = np.asarray(position_m, dtype=np.float64).reshape(-1)
        velocity = None if velocity_m_s is None else np.asarray(velocity_m_s, dtype=np.float64)
        with self._lock:
            now_s = self._ctx.clock.now_s()
            # first catch up with the link: after a stall the queued HEARTBEATs and our own
            # stream gap must be judged before anything is sent (PX4 re-enters OFFBOARD as soon
            # as setpoints resume, which would hide its failsafe)
            self._service_locked(now_s)
            if (
                position.shape != (2,)
                or not np.all(np.isfinite(position))
                or not math.isfinite(altitude_m)
                or (
                    velocity is not None
                    and (velocity.shape != (2,) or not np.all(np.isfinite(velocity)))
                )
            ):
                self._counters["bad_references"] += 1
                return
            frames = self._ensure_frames()
            if self.phase == "holding" and frames is not None and self._conn is not None:
                self._resume_after_hold(now_s)
            forward = self.phase == "airborne" or (
                self.phase == "failsafe"
                and self._takeover is not None
                and self._takeover.policy == "reenter"
            )
            if frames is None or self._conn is None or not forward:
                self._counters["setpoints_dropped"] += 1
                return
            north, east = frames.to_local_ned(position)
            velocity_ne: tuple[float, float] | None = None
            if velocity is not None and self._cfg.velocity_feedforward:
                speed = float(np.hypot(velocity[0], velocity[1]))
                if speed > self._cfg.max_feedforward_m_s:
                    velocity = velocity * (self._cfg.max_feedforward_m_s / speed)
                    self._counters["feedforward_clamped"] += 1
                velocity_ne = FrameTransform.velocity_to_local_ned(velocity)
            setpoint = LocalSetpoint(
                north, east, FrameTransform.altitude_to_down(altitude_m), velocity_ne
            )
            self._reference = Reference(setpoint, now_s)
            self._send_setpoint(setpoint, now_s)

    def _resume_after_hold(self, now_s: float) -> None:
        """A formation reference after `hold()`: the caller flies formation again (the agent
        node sends none while it holds, so one arriving means `activate`/`resume`). An
        airborne vehicle follows at once if its autopilot still is in GUIDED/OFFBOARD
        (ArduPilot holds by a setpoint there), else it re-enters it as `takeoff()` does
        (PX4 holds in AUTO_LOITER: stream, OFFBOARD; the references are dropped for that
        second). Not during a takeover, nor on the ground."""
        flavour = self._flavour
        if flavour is None or self._takeover is not None or not self._is_airborne(now_s):
            return
        guided = flavour.is_guided(self._tel.custom_mode) and self._tracker.pending_name is None
        self._event(
            "operator",
            "formation reference after a hold: "
            + ("following it" if guided else f"re-entering {self._mode_name(flavour.guided_mode)}"),
            now_s,
            self._mode_name(self._tel.custom_mode),
        )
        self._requested_mode = flavour.guided_mode
        if guided:
            self._set_phase("airborne", now_s)
        else:
            self._takeoff_requested = True
            self._begin_sequence(now_s)

    def takeoff(self, altitude_m: float) -> None:
        """Request take-off to `altitude_m` above the EKF origin (or resume after hold/failsafe)."""
        with self._lock:
            self._target_alt_m = float(altitude_m)
            self._takeoff_requested = True
            now_s = self._ctx.clock.now_s()
            if self.phase in RESUMABLE_PHASES:
                self.last_error = None if self.phase == "error" else self.last_error
                self._end_takeover(now_s, "operator resumes formation flight (takeoff)")
                self._begin_sequence(now_s)

    def land(self) -> None:
        with self._lock:
            self._takeoff_requested = False
            if self._flavour is None or self.phase in ("connecting", "landed"):
                return
            now_s = self._ctx.clock.now_s()
            self._end_takeover(now_s, "operator lands")
            command, params = self._flavour.land_command()
            self._tracker.submit("land", command, params, now_s)
            self._requested_mode = self._flavour.land_mode
            self._stream_target = None
            self._reference = None
            self._set_phase("landing", now_s)

    def hold(self) -> None:
        """Hold where the vehicle is. Ignored (with a warning) during a takeover: `hold()` is
        also what an agent does when it stops, and the autopilot's own failsafe is safer then
        than a hover wherever the drone happens to be; `land()` or `takeoff()` act instead."""
        with self._lock:
            flavour = self._flavour
            if flavour is None or self.phase not in ("airborne", *SEQUENCE_PHASES):
                if flavour is not None and self._takeover is not None:
                    self._warn(
                        f"hold ignored: {flavour.display_name} flies {self._takeover.mode} on "
                        "its own (land or takeoff act)",
                        self._ctx.clock.now_s(),
                    )
                return
            now_s = self._ctx.clock.now_s()
            self._takeoff_requested = False
            self._stream_target = None
            hold = flavour.hold_command(flavour.is_guided(self._tel.custom_mode))
            if hold is not None:
                self._tracker.submit("hold", hold[0], hold[1], now_s)
                self._reference = None
            elif self._local_ned is not None:
                north, east, down = self._local_ned
                self._reference = Reference(LocalSetpoint(north, east, down), now_s)
                self._send_setpoint(self._reference.setpoint, now_s)
            self._requested_mode = flavour.hold_mode
            self._set_phase("holding", now_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def set_reenter_on_failsafe(self, enabled: bool) -> None:
        """Choose the takeover policy from now on (`reenter_on_failsafe`; module docstring)."""
        with self._lock:
            self._reenter_policy = bool(enabled)

    def ground_truth_m(self) -> FloatArray | None:
        """A real autopilot knows no ground truth: only its estimate (`estimate()`)."""
        return None

    # ----------------------------------------------------------------- introspection
    def counters(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._counters)
            out["sent_commands"] = self._tracker.sent
            out["command_retries"] = self._tracker.retried
            out["unsigned_refused"] = self._refused[0]
            return out

    def warnings(self) -> list[str]:
        with self._lock:
            return list(self._warnings)

    def takeover(self) -> str | None:
        """`Vehicle.takeover()`: why the autopilot flies the drone on its own, e.g.
        "ArduPilot flies RTL: mode changed GUIDED -> RTL without being asked (autopilot:
        "GCS Failsafe")"; None while the adapter flies it (`takeover_state()`: the details)."""
        with self._lock:
            t = self._takeover
            if t is None or self._flavour is None:
                return None
            said = f' (autopilot: "{t.autopilot_text}")' if t.autopilot_text else ""
            return f"{self._flavour.display_name} flies {t.mode}: {t.cause}{said}"

    def takeover_state(self) -> Takeover | None:
        """Set while the autopilot, not the adapter, flies the drone (module docstring)."""
        with self._lock:
            return self._takeover

    def drain_events(self) -> list[VehicleEvent]:
        """Events since the previous call, oldest first (each is handed out once)."""
        with self._lock:
            out, self._new_events = self._new_events, []
            return out

    def events(self) -> list[VehicleEvent]:
        """The last `MAX_EVENTS` events, oldest first."""
        with self._lock:
            return list(self._events)

    def setpoint_rtt_s(self) -> list[float]:
        """Round trips SET_POSITION_TARGET_LOCAL_NED → POSITION_TARGET_LOCAL_NED echoing its
        time_boot_ms (the simvehicle echoes it; real autopilots report their own clock, so this
        stays empty or sparse with them)."""
        with self._lock:
            return list(self._rtt_s)

    def status(self) -> dict[str, object]:
        with self._lock:
            now_s = self._ctx.clock.now_s()
            takeover = self._takeover
            return {
                "phase": self.phase,
                "last_error": self.last_error,
                "autopilot": self._flavour.display_name if self._flavour else None,
                "mode": self._mode_name(self._tel.custom_mode) if self._flavour else None,
                "armed": self._tel.armed,
                "link_alive": self._link_alive,
                "not_ready_reason": self._not_ready_reason(),
                "target_system": self._target_system,
                "autopilot_time_s": self._autopilot_time_s,
                "heartbeat_age_s": None
                if self._last_heartbeat_rx_s is None
                else now_s - self._last_heartbeat_rx_s,
                "covariance_source": self.covariance_source,
                "pending_command": self._tracker.pending_name,
                "takeover": None
                if takeover is None
                else {
                    "since_s": takeover.since_s,
                    "mode": takeover.mode,
                    "cause": takeover.cause,
                    "policy": takeover.policy,
                },
            }

    def not_ready_reason(self) -> str | None:
        with self._lock:
            return self._not_ready_reason()

    @property
    def custom_mode(self) -> int:
        return self._tel.custom_mode

    # ----------------------------------------------------------------- service
    def _service_guarded(self, now_s: float) -> None:
        with self._lock:
            self._service_locked(now_s)

    def _service_locked(self, now_s: float) -> None:
        """`_service`; a link error is reported, never fatal to the thread."""
        try:
            self._service(now_s)
        except (OSError, ValueError) as error:
            self._counters["io_errors"] += 1
            if now_s - self._last_io_error_s >= IO_ERROR_REPORT_EVERY_S:
                self._last_io_error_s = now_s
                self._warn(f"MAVLink link error: {error}", now_s)

    def _service(self, now_s: float) -> None:
        if self._conn is None:
            return
        if self._last_service_s is not None:
            now_s = max(now_s, self._last_service_s)
            gap_s = now_s - self._last_service_s
            if gap_s > self._cfg.stall_after_s:
                self._counters["stalls"] += 1
                self._event(
                    "stall",
                    f"adapter not serviced for {gap_s:.2f} s (process stopped or overloaded)",
                    now_s,
                )
        self._last_service_s = now_s
        drained = False
        for _ in range(self._cfg.max_messages_per_poll):
            msg = self._conn.recv_match(blocking=False)
            if msg is None:
                drained = True
                break
            self._handle(msg, now_s)
        self._counters["unsigned_refused"] = self._refused[0]
        if now_s >= self._next_heartbeat_s:
            self._send_heartbeat(now_s)
        if drained:  # with messages still queued (after a stall) a HEARTBEAT may be among them
            self._check_link(now_s)
        outcome = self._tracker.poll(now_s)
        if outcome is not None:
            self._on_outcome(outcome, now_s)
        self._advance(now_s)
        self._check_stream_gap(now_s)
        self._stream(now_s)
        if self._stream_requests and now_s >= self._stream_requests[0]:
            self._stream_requests.pop(0)
            self._request_streams()

    def _estimate_locked(self) -> VehicleEstimate | None:
        if self._local_ned is None or self._local_rx_s is None:
            return None
        frames = self._ensure_frames()
        if frames is None:
            return None
        now_s = self._ctx.clock.now_s()
        north, east, down = self._local_ned
        odometry_fresh = (
            self._odometry_rx_s is not None
            and now_s - self._odometry_rx_s < self._cfg.link_lost_after_s
        )
        if self._cfg.require_gps and self._gps_eph_cm is None and not odometry_fresh:
            return None  # how good the position is is not known yet (no GPS_RAW_INT)
        cov, self.covariance_source = position_covariance_m2(
            pose_covariance=self._odometry_cov if odometry_fresh else None,
            h_acc_mm=self._gps_h_acc_mm,
            eph_cm=self._gps_eph_cm,
            min_sigma_m=self._cfg.min_position_sigma_m,
            unknown_sigma_m=self._cfg.unknown_position_sigma_m,
        )
        fresh = now_s - self._local_rx_s < self._cfg.link_lost_after_s
        return VehicleEstimate(
            position_m=frames.to_swarm(north, east),
            altitude_m=FrameTransform.down_to_altitude(down),
            covariance_m2=cov,
            armed=self._tel.armed,
            # the `Vehicle` contract (`requires_takeoff`): airborne = in the air *and* following
            # formation setpoints, so not during the take-off sequence, whose climb streams the
            # adapter's own target and drops the node's references (the node's planned join
            # would otherwise run on paper while the drone still climbs, issue 13)
            airborne=self._is_airborne(now_s) and self.phase not in SEQUENCE_PHASES,
            healthy=self._link_alive and fresh and self._takeover is None,
            time_s=self._local_rx_s,
        )

    def _not_ready_reason(self) -> str | None:
        if self._flavour is None:
            return "no autopilot HEARTBEAT yet"
        if self._cfg.skip_readiness_check:
            return None
        return self._flavour.readiness(self._tel, require_gps=self._cfg.require_gps)

    def _mode_name(self, custom_mode: int) -> str:
        return self._flavour.mode_name(custom_mode) if self._flavour else str(custom_mode)

    # ----------------------------------------------------------------- events
    def _event(
        self, kind: EventKind, text: str, now_s: float, mode: str | None = None
    ) -> VehicleEvent:
        event = VehicleEvent(now_s, kind, text, mode, self._autopilot_time_s)
        self._events.append(event)
        self._new_events = [*self._new_events[-(MAX_EVENTS - 1) :], event]
        return event

    def _warn(self, text: str, now_s: float) -> None:
        stamped = f"t={now_s - self._start_s:.1f} s: {text}"
        self._warnings.append(stamped)
        LOG.warning("%s: %s", self._ctx.agent_id, stamped)

    def _latest_statustext(self, now_s: float) -> str | None:
        if not self._tel.statustexts or self._statustext_rx_s is None:
            return None
        return (
            self._tel.statustexts[-1]
            if now_s - self._statustext_rx_s < STATUSTEXT_FRESH_S
            else None
        )

    def _begin_takeover(self, now_s: float, cause: str) -> None:
        flavour = self._flavour
        assert flavour is not None
        policy: TakeoverPolicy = "reenter" if self._reenter_policy else "wait_for_operator"
        mode = self._mode_name(self._tel.custom_mode)
        said = self._latest_statustext(now_s)
        self._takeover = Takeover(now_s, mode, cause, policy, self._autopilot_time_s, said)
        self._counters["takeovers"] += 1
        action = (
            f"re-entering {self._mode_name(flavour.guided_mode)} when {flavour.display_name} allows"
            if policy == "reenter"
            else "formation flight stopped for this drone, waiting for the operator"
        )
        where = "leaves" if flavour.is_guided(self._tel.custom_mode) else "took over in"
        text = f"{flavour.display_name} {where} {mode}: {cause}" + (
            f' (autopilot: "{said}")' if said else ""
        )
        self._warn(f"{text}; {action}", now_s)
        self._event("takeover", f"{text}; {action}", now_s, mode)
        self._tracker.cancel()
        self._stream_target = None
        self._takeoff_requested = False
        self._requested_mode = flavour.guided_mode if policy == "reenter" else None
        self._reenter_tries = 0
        self._next_reenter_s = now_s + (
            self._cfg.reenter_interval_s if flavour.stream_before_mode else 0.0
        )
        if policy == "wait_for_operator":
            self._reference = None
        self._set_phase("failsafe", now_s)

    def _end_takeover(self, now_s: float, why: str) -> None:
        if self._takeover is None:
            return
        self._takeover = None
        self._event("operator", why, now_s, self._mode_name(self._tel.custom_mode))
        LOG.info("%s: takeover ended: %s", self._ctx.agent_id, why)

    def _on_mode_change(self, previous: int, current: int, now_s: float) -> None:
        flavour = self._flavour
        assert flavour is not None
        self._counters["mode_changes"] += 1
        name, before = self._mode_name(current), self._mode_name(previous)
        requested = self._requested_mode is not None and flavour.same_mode(
            current, self._requested_mode
        )
        self._event(
            "mode_change",
            f"{flavour.display_name} mode {before} -> {name}"
            + (" (requested)" if requested else ""),
            now_s,
            name,
        )
        takeover = self._takeover
        if takeover is not None:
            self._takeover = replace(takeover, mode=name)  # the mode the autopilot flies now
            if requested and flavour.is_guided(current):
                self._reentered(now_s)
            return
        # after touchdown an autopilot may switch mode on its own before it disarms
        on_ground = self.phase == "landing" and not self._is_airborne(now_s)
        if not requested and self.phase in CONTROLLED_PHASES and self._tel.armed and not on_ground:
            self._begin_takeover(now_s, f"mode changed {before} -> {name} without being asked")

    def _reentered(self, now_s: float) -> None:
        """A HEARTBEAT in GUIDED/OFFBOARD during a "reenter" takeover ends it."""
        takeover, flavour = self._takeover, self._flavour
        if takeover is None or takeover.policy != "reenter" or flavour is None:
            return
        self._takeover = None
        self._counters["reentries"] += 1
        name = self._mode_name(self._tel.custom_mode)
        text = f"{flavour.display_name} back in {name} after {now_s - takeover.since_s:.1f} s"
        self._event("reentered", text, now_s, name)
        LOG.warning("%s: %s", self._ctx.agent_id, text)
        self._set_phase("airborne", now_s)

    def _check_stream_gap(self, now_s: float) -> None:
        """PX4 leaves OFFBOARD after COM_OF_LOSS_T without setpoints: if our stream had such a
        gap, it has (or is about to), whatever its 1 Hz HEARTBEAT says yet."""
        flavour = self._flavour
        if (
            flavour is None
            or not flavour.stream_before_mode
            or self._takeover is not None
            or self.phase not in ("taking_off", "airborne")
            or not self._tel.armed
            or self._last_setpoint_tx_s is None
        ):
            return
        gap_s = now_s - self._last_setpoint_tx_s
        if gap_s > self._cfg.px4_offboard_loss_s:
            self._begin_takeover(
                now_s,
                f"our setpoint stream stopped for {gap_s:.1f} s > COM_OF_LOSS_T "
                f"{self._cfg.px4_offboard_loss_s:g} s (offboard-loss failsafe)",
            )

    # ----------------------------------------------------------------- receive side
    def _handle(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if getattr(msg, "reason", "") != "Invalid signature":
                self._counters["bad_data"] += 1
            return
        if kind.startswith("UNKNOWN_"):
            self._counters["unknown"] += 1
            return
        self._counters["received"] += 1
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, src, now_s)
            return
        if self._target_system is None or src != self._target_system:
            self._counters["other_system"] += 1
            return
        handler = getattr(self, "_rx_" + kind.lower(), None)
        if handler is not None:
            handler(msg, now_s)

    def _on_heartbeat(self, msg: Any, src: int, now_s: float) -> None:
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or msg.type == mavlink2.MAV_TYPE_GCS:
            self._counters["other_system"] += 1
            return
        if self._target_system is None:
            self._target_system = src
        if src != self._target_system or msg.get_srcComponent() != self._cfg.target_component:
            self._counters["other_system"] += 1
            return
        if self._flavour is None:
            cls = FLAVOURS.get(msg.autopilot)
            if cls is None:
                self._fail(f"unsupported autopilot MAV_AUTOPILOT={msg.autopilot}", now_s)
                return
            self._flavour = cls()
            self._stream_requests = [now_s + dt for dt in STREAM_REQUEST_AFTER_S]
            self._set_phase("waiting_ready", now_s)
        self._last_heartbeat_rx_s = now_s
        previous = self._tel.custom_mode if self._mode_seen else None
        self._tel.custom_mode = int(msg.custom_mode)
        self._tel.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self._tel.system_status = int(msg.system_status)
        self._mode_seen = True
        if previous is not None and previous != self._tel.custom_mode:
            self._on_mode_change(previous, self._tel.custom_mode, now_s)
        elif self._takeover is not None and self._flavour.is_guided(self._tel.custom_mode):
            # a stream-gap takeover may end before any HEARTBEAT showed the failsafe mode:
            # PX4 re-enters OFFBOARD within ~0.25 s of setpoints resuming, its HEARTBEAT is 1 Hz
            self._reentered(now_s)

    def _rx_sys_status(self, msg: Any, _now_s: float) -> None:
        self._tel.sensors_present = int(msg.onboard_control_sensors_present)
        self._tel.sensors_enabled = int(msg.onboard_control_sensors_enabled)
        self._tel.sensors_health = int(msg.onboard_control_sensors_health)

    def _rx_ekf_status_report(self, msg: Any, _now_s: float) -> None:
        self._tel.ekf_flags = int(msg.flags)

    def _rx_gps_raw_int(self, msg: Any, _now_s: float) -> None:
        self._tel.gps_fix_type = int(msg.fix_type)
        self._gps_h_acc_mm = int(getattr(msg, "h_acc", 0) or 0)
        self._gps_eph_cm = int(msg.eph)

    def _rx_local_position_ned(self, msg: Any, now_s: float) -> None:
        values = (float(msg.x), float(msg.y), float(msg.z))
        if not all(math.isfinite(v) for v in values):
            self._counters["bad_data"] += 1
            return
        self._local_ned = values
        self._local_rx_s = now_s
        self._autopilot_time_s = int(msg.time_boot_ms) / 1000.0
        self._tel.have_local_position = True

    def _rx_odometry(self, msg: Any, now_s: float) -> None:
        if msg.frame_id not in (mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_FRD):
            return
        self._odometry_cov = [float(v) for v in msg.pose_covariance]
        self._odometry_rx_s = now_s
        if self._local_rx_s is None or now_s - self._local_rx_s > 0.5:
            values = (float(msg.x), float(msg.y), float(msg.z))
            if all(math.isfinite(v) for v in values):
                self._local_ned = values
                self._local_rx_s = now_s
                self._tel.have_local_position = True

    def _rx_global_position_int(self, msg: Any, now_s: float) -> None:
        self._global_fix = (msg.lat * 1e-7, msg.lon * 1e-7, now_s)

    def _rx_home_position(self, msg: Any, _now_s: float) -> None:
        lat0, lon0 = self._cfg.swarm_origin_lat_deg, self._cfg.swarm_origin_lon_deg
        if self._frames is None and lat0 is not None and lon0 is not None:
            self._frames = FrameTransform(
                origin_offset_from_fix(
                    msg.latitude * 1e-7,
                    msg.longitude * 1e-7,
                    float(msg.x),
                    float(msg.y),
                    lat0,
                    lon0,
                )
            )

    def _rx_extended_sys_state(self, msg: Any, now_s: float) -> None:
        self._landed_state = int(msg.landed_state)
        self._landed_state_rx_s = now_s

    def _rx_statustext(self, msg: Any, now_s: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = text.rstrip("\x00").strip()
        if not text:
            return
        self._tel.statustexts = [*self._tel.statustexts[-4:], text]
        self._statustext_rx_s = now_s

    def _rx_command_ack(self, msg: Any, now_s: float) -> None:
        outcome = self._tracker.on_ack(int(msg.command), int(msg.result), now_s)
        if outcome is not None:
            self._on_outcome(outcome, now_s)

    def _rx_position_target_local_ned(self, msg: Any, now_s: float) -> None:
        sent_s = self._sent_ms.pop(int(msg.time_boot_ms), None)
        if sent_s is not None:
            self._rtt_s.append(now_s - sent_s)

    # ----------------------------------------------------------------- sequence
    def _set_phase(self, phase: str, now_s: float | None = None) -> None:
        self.phase = phase
        self._phase_since_s = self._ctx.clock.now_s() if now_s is None else now_s

    def _fail(self, message: str, now_s: float) -> None:
        self.last_error = message
        self._warn(message, now_s)
        self._stream_target = None
        self._reference = None
        self._takeoff_requested = False
        self._tracker.cancel()
        self._set_phase("error", now_s)

    def _hint(self, command_name: str, result: int | None) -> str:
        texts = self._tel.statustexts
        if texts and result is not None:
            return texts[-1]
        return self._flavour.refusal_hint(command_name, result) if self._flavour else ""

    def _begin_sequence(self, now_s: float) -> None:
        flavour = self._flavour
        if flavour is None or (self._local_ned is None and not self._cfg.skip_readiness_check):
            return
        self._tel.statustexts = []
        north, east, down = self._local_ned if self._local_ned is not None else (0.0, 0.0, 0.0)
        climbing = flavour.climbs_with_setpoints or (-down > 1.0)
        target_down = FrameTransform.altitude_to_down(self._target_alt_m) if climbing else down
        self._stream_target = (north, east, target_down)
        self._reference = None
        # PX4 re-enters OFFBOARD by itself once setpoints stream again: that is requested now
        self._requested_mode = flavour.guided_mode
        self._mode_attempts = 0
        if flavour.stream_before_mode and not flavour.is_guided(self._tel.custom_mode):
            self._start_streaming(now_s)
        else:
            self._submit_mode(now_s)

    def _start_streaming(self, now_s: float) -> None:
        self._stream_since_s = now_s
        self._next_stream_s = now_s
        self._set_phase("streaming", now_s)

    def _submit_mode(self, now_s: float) -> None:
        assert self._flavour is not None
        self._tracker.submit(
            "set_mode", mavlink2.MAV_CMD_DO_SET_MODE, self._flavour.guided_params(), now_s
        )
        self._requested_mode = self._flavour.guided_mode
        self._mode_attempts += 1
        self._set_phase("setting_mode", now_s)

    def _retry_mode(self, outcome: CommandOutcome, now_s: float) -> bool:
        """A refused OFFBOARD switch while PX4 needs our stream first: PX4 refuses it when the
        stream had a gap (a host stalled by load is enough), so stream again and retry, up to
        `offboard_attempts` switches; False once they are used up (then it is an error)."""
        flavour = self._flavour
        if (
            flavour is None
            or outcome.name != "set_mode"
            or self.phase != "setting_mode"
            or not flavour.stream_before_mode
            or self._mode_attempts >= self._cfg.offboard_attempts
        ):
            return False
        self._counters["mode_refusals"] += 1
        text = (
            f"{outcome.error}; streaming setpoints again before attempt "
            f"{self._mode_attempts + 1} of {self._cfg.offboard_attempts}"
        )
        self._event("mode_refused", text, now_s, self._mode_name(flavour.guided_mode))
        self._warn(text, now_s)
        self._start_streaming(now_s)
        return True

    def _on_outcome(self, outcome: CommandOutcome, now_s: float) -> None:
        if outcome.name == "reenter":
            if not outcome.accepted and outcome.error is not None:
                self._event("reenter_refused", str(outcome.error), now_s)
                self._warn(str(outcome.error), now_s)
            return
        if not outcome.accepted:
            assert outcome.error is not None
            if not self._retry_mode(outcome, now_s):
                self._fail(str(outcome.error), now_s)
            return
        flavour = self._flavour
        if flavour is None:
            return
        if outcome.name == "set_mode" and self.phase == "setting_mode":
            if self._tel.armed:
                self._after_arm(now_s)
            else:
                self._tracker.submit(
                    "arm",
                    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                    (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                    now_s,
                )
                self._set_phase("arming", now_s)
        elif outcome.name == "arm" and self.phase == "arming":
            self._tel.armed = True
            self._after_arm(now_s)

    def _after_arm(self, now_s: float) -> None:
        assert self._flavour is not None
        altitude_m = -self._local_ned[2] if self._local_ned is not None else 0.0
        if not self._flavour.climbs_with_setpoints and altitude_m < 1.0:
            command, params = self._flavour.takeoff_command(self._target_alt_m, None)
            self._tracker.submit("takeoff", command, params, now_s)
        self._set_phase("taking_off", now_s)

    def _advance(self, now_s: float) -> None:
        flavour = self._flavour
        if flavour is None:
            return
        phase = self.phase
        if phase == "waiting_ready" and self._not_ready_reason() is None:
            self._set_phase("ready", now_s)
            if self._takeoff_requested:
                self._begin_sequence(now_s)
        elif phase == "streaming":
            assert self._stream_since_s is not None
            last_s = self._last_setpoint_tx_s
            # after a stall the stream's next setpoint restarts the count (`_send_setpoint`)
            flowing = last_s is not None and now_s - last_s < PX4_STREAM_GAP_S
            if flowing and now_s - self._stream_since_s >= self._cfg.px4_stream_before_offboard_s:
                self._submit_mode(now_s)
        elif phase == "taking_off":
            altitude_m = -self._local_ned[2] if self._local_ned is not None else 0.0
            settled = self._tracker.pending_name is None
            if (
                settled
                and self._tel.armed
                and flavour.is_guided(self._tel.custom_mode)
                and altitude_m >= self._target_alt_m - self._cfg.airborne_tolerance_m
            ):
                if self._stream_target is not None:
                    # keep streaming where the climb ended until the first formation reference
                    self._reference = Reference(LocalSetpoint(*self._stream_target), now_s)
                self._stream_target = None
                self._takeoff_requested = False
                self._set_phase("airborne", now_s)
            elif now_s - self._phase_since_s > self._cfg.takeoff_timeout_s:
                self._fail(
                    f"takeoff timed out after {self._cfg.takeoff_timeout_s:g} s at "
                    f"{altitude_m:.1f} m",
                    now_s,
                )
            elif settled and not self._tel.armed and now_s - self._phase_since_s > 1.0:
                self._fail(f"disarmed by {flavour.display_name} during takeoff", now_s)
        elif phase == "landing" and not self._tel.armed and self._tracker.pending_name is None:
            self._set_phase("landed", now_s)
        elif phase == "airborne" and not self._tel.armed:
            self._fail(f"{flavour.display_name} disarmed in flight", now_s)
        elif phase == "holding" and not self._tel.armed:
            self._set_phase("landed", now_s)
        elif phase == "failsafe":
            self._advance_takeover(now_s)

    def _advance_takeover(self, now_s: float) -> None:
        flavour, takeover = self._flavour, self._takeover
        assert flavour is not None
        if not self._tel.armed:
            mode = self._mode_name(self._tel.custom_mode)
            self._event(
                "landed", f"disarmed under {flavour.display_name} control ({mode})", now_s, mode
            )
            self._takeover = None
            self._reference = None
            self._set_phase("landed", now_s)
            return
        if (
            takeover is None
            or takeover.policy != "reenter"
            or flavour.is_landing(self._tel.custom_mode)
            or self._tracker.pending_name is not None
            or now_s < self._next_reenter_s
        ):
            return
        if self._reenter_tries >= self._cfg.reenter_attempts:
            self._takeover = replace(takeover, policy="wait_for_operator")
            self._reference = None
            self._requested_mode = None
            self._warn(
                f"{flavour.display_name} stayed out of {self._mode_name(flavour.guided_mode)} "
                f"after {self._reenter_tries} re-entry attempts: waiting for the operator",
                now_s,
            )
            return
        self._reenter_tries += 1
        self._next_reenter_s = now_s + self._cfg.reenter_interval_s
        self._tracker.submit(
            "reenter", mavlink2.MAV_CMD_DO_SET_MODE, flavour.guided_params(), now_s
        )

    def _is_airborne(self, now_s: float) -> bool:
        if (
            self._landed_state is not None
            and self._landed_state_rx_s is not None
            and (now_s - self._landed_state_rx_s < 3.0)
        ):
            return self._tel.armed and self._landed_state in AIRBORNE_LANDED_STATES
        altitude_m = -self._local_ned[2] if self._local_ned is not None else 0.0
        return self._tel.armed and altitude_m > 0.5

    def _check_link(self, now_s: float) -> None:
        alive = self._last_heartbeat_rx_s is not None and (
            now_s - self._last_heartbeat_rx_s < self._cfg.link_lost_after_s
        )
        if self._link_alive and not alive:
            self._counters["link_lost_events"] += 1
            text = f"autopilot HEARTBEAT lost for > {self._cfg.link_lost_after_s:g} s"
            self._warn(text, now_s)
            self._event("link_lost", text, now_s)
        elif alive and not self._link_alive and self._counters["link_lost_events"]:
            self._event("link_restored", "autopilot HEARTBEAT back", now_s)
        self._link_alive = alive

    def _ensure_frames(self) -> FrameTransform | None:
        if self._frames is not None:
            return self._frames
        lat0, lon0 = self._cfg.swarm_origin_lat_deg, self._cfg.swarm_origin_lon_deg
        if lat0 is not None and lon0 is not None:
            fix = self._global_fix
            if (
                fix is not None
                and self._local_ned is not None
                and self._local_rx_s is not None
                and abs(fix[2] - self._local_rx_s) < 0.2
            ):
                self._frames = FrameTransform(
                    origin_offset_from_fix(
                        fix[0], fix[1], self._local_ned[0], self._local_ned[1], lat0, lon0
                    )
                )
            return self._frames
        if self._local_ned is not None:
            north, east, _ = self._local_ned
            initial = np.asarray(self._ctx.initial_position_m, dtype=np.float64).reshape(2)
            self._frames = FrameTransform(initial - np.array([east, north]))
        return self._frames

    # ----------------------------------------------------------------- send side
    def _stream_setpoint(self, now_s: float) -> LocalSetpoint | None:
        """What the stream sends now, or None (module docstring: when the adapter streams)."""
        flavour = self._flavour
        if flavour is None:
            return None
        if self.phase in SEQUENCE_PHASES:
            target = self._stream_target
            if target is None:
                return None
            climbing_by_setpoint = (
                self.phase == "taking_off"
                and self._tracker.pending_name is None
                and target[2] < -1.0
            )
            return (
                LocalSetpoint(*target)
                if flavour.climbs_with_setpoints or climbing_by_setpoint
                else None
            )
        takeover = self._takeover
        streams = self.phase in ("airborne", "holding") or (
            self.phase == "failsafe" and takeover is not None and takeover.policy == "reenter"
        )
        if not streams or self._reference is None:
            return None
        return self._reference.at(now_s, self._cfg.reference_hold_after_s)

    def _stream(self, now_s: float) -> None:
        """Re-send at `setpoint_stream_rate_hz` on a deadline schedule (a fresh reference from
        `send_reference` pushes the next deadline back: the stream only fills gaps)."""
        if now_s + 1e-9 < self._next_stream_s:
            return
        setpoint = self._stream_setpoint(now_s)
        if setpoint is None:
            return
        deadline_s = self._next_stream_s
        self._send_setpoint(setpoint, now_s)
        self._counters["streamed_setpoints"] += 1
        period_s = 1.0 / self._cfg.setpoint_stream_rate_hz
        if deadline_s > now_s - period_s:
            self._next_stream_s = deadline_s + period_s

    def _send_setpoint(self, setpoint: LocalSetpoint, now_s: float) -> None:
        time_boot_ms = int((now_s - self._start_s) * 1000.0) & 0xFFFFFFFF
        velocity = setpoint.velocity_ne_m_s
        self._conn.mav.set_position_target_local_ned_send(
            time_boot_ms,
            self._target_system or 0,
            self._cfg.target_component,
            mavlink2.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_POSITION_ONLY if velocity is None else TYPE_MASK_POSITION_VELOCITY,
            setpoint.north_m,
            setpoint.east_m,
            setpoint.down_m,
            0.0 if velocity is None else velocity[0],
            0.0 if velocity is None else velocity[1],
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        self._counters["sent_setpoints"] += 1
        previous_s = self._last_setpoint_tx_s
        if self.phase == "streaming" and (
            previous_s is None or now_s - previous_s >= PX4_STREAM_GAP_S
        ):
            self._stream_since_s = now_s  # PX4 counts its > 2 Hz stream from after the gap
        self._last_setpoint_tx_s = now_s
        self._next_stream_s = now_s + 1.0 / self._cfg.setpoint_stream_rate_hz
        if time_boot_ms not in self._sent_ms:
            self._sent_ms[time_boot_ms] = now_s
            if len(self._sent_ms) > RTT_MATCH_WINDOW:
                self._sent_ms.popitem(last=False)

    def _send_command(self, command: int, params: Params, confirmation: int) -> None:
        self._conn.mav.command_long_send(
            self._target_system or 0, self._cfg.target_component, command, confirmation, *params
        )

    def _request_streams(self) -> None:
        """Ask for the telemetry we need (MAV_CMD_SET_MESSAGE_INTERVAL, untracked, repeated).

        ArduPilot streams only what a GCS asked for on a link (SRx_* rates, often 0 on SITL's
        SERIAL0 without MAVProxy); PX4's onboard link already streams most of it. Both honour
        SET_MESSAGE_INTERVAL; the ACKs are ignored (the tracker only matches its own command).
        HEARTBEAT is asked for faster, so a mode change is seen sooner (ArduPilot honours it).
        """
        fast_us = 1e6 / self._cfg.telemetry_rate_hz
        requests = [(i, 1e6) for i in SLOW_MESSAGES] + [(i, fast_us) for i in FAST_MESSAGES]
        requests.append(
            (mavlink2.MAVLINK_MSG_ID_HEARTBEAT, 1e6 / self._cfg.autopilot_heartbeat_rate_hz)
        )
        requests += [(i, -1.0) for i in UNUSED_MESSAGES]
        for msg_id, interval_us in requests:
            self._send_command(
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                (float(msg_id), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0),
                0,
            )

    def _send_heartbeat(self, now_s: float) -> None:
        kind = (
            mavlink2.MAV_TYPE_GCS
            if self._cfg.heartbeat_type == "gcs"
            else mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        )
        self._conn.mav.heartbeat_send(
            kind, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
        )
        self._counters["sent_heartbeats"] += 1
        self._next_heartbeat_s = now_s + 1.0 / self._cfg.heartbeat_rate_hz
