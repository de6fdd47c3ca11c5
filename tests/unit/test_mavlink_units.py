"""Pure parts of the MAVLink adapter: frames, covariance rule, encodings, commands, sim model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as m

from swarmform.config.mavlink import MavlinkConfig
from swarmform.runtime.clock import ManualClock
from swarmform.vehicles.mavlink.commands import CommandTracker
from swarmform.vehicles.mavlink.covariance import position_covariance_m2
from swarmform.vehicles.mavlink.frames import (
    FrameTransform,
    enu_to_geodetic,
    geodetic_to_enu,
    origin_offset_from_fix,
)
from swarmform.vehicles.mavlink.link import (
    TYPE_MASK_POSITION_ONLY,
    TYPE_MASK_POSITION_VELOCITY,
    parse_url,
    signing_key_bytes,
)
from swarmform.vehicles.mavlink.modes import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_OFFBOARD,
    CopterMode,
    Px4MainMode,
    px4_custom_mode,
    px4_decode,
    px4_mode_name,
)
from swarmform.vehicles.mavlink.setpoints import LocalSetpoint, Reference
from swarmform.vehicles.mavlink.simvehicle import SimVehicle, SimVehicleParams
from tests.mavlink_helpers import InProcessAutopilot


def test_frames_round_trip_and_offsets() -> None:
    f = FrameTransform(np.array([10.0, -5.0]))
    p = f.to_swarm(north_m=2.0, east_m=3.0)
    np.testing.assert_allclose(p, [13.0, -3.0])
    assert f.to_local_ned(p) == pytest.approx((2.0, 3.0))
    assert FrameTransform.altitude_to_down(5.0) == -5.0
    lat0, lon0 = -35.363261, 149.165230
    enu = geodetic_to_enu(lat0 + 1e-3, lon0 + 1e-3, lat0, lon0)
    assert enu[1] == pytest.approx(6378100 * math.radians(1e-3))
    assert enu[0] == pytest.approx(
        6378100 * math.radians(1e-3) * math.cos(math.radians(lat0)), rel=1e-4
    )
    lat, lon = enu_to_geodetic(np.array([120.0, -80.0]), lat0, lon0)
    np.testing.assert_allclose(geodetic_to_enu(lat, lon, lat0, lon0), [120.0, -80.0], atol=1e-3)
    # vehicle whose home is 30 m east of the swarm origin, currently at local (N=1, E=2)
    hlat, hlon = enu_to_geodetic(np.array([32.0, 1.0]), lat0, lon0)
    np.testing.assert_allclose(
        origin_offset_from_fix(hlat, hlon, 1.0, 2.0, lat0, lon0), [30.0, 0.0], atol=1e-3
    )


def test_covariance_rule_order_and_floor() -> None:
    cov = [math.nan] * 21
    c, src = position_covariance_m2(
        pose_covariance=cov, h_acc_mm=500, eph_cm=80, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert src == "gps_h_acc" and c == pytest.approx(np.eye(2) * 0.25)
    cov[0], cov[1], cov[6] = 0.04, 0.01, 0.09  # NED xx, xy, yy → ENU [[yy, xy], [xy, xx]]
    c, src = position_covariance_m2(
        pose_covariance=cov, h_acc_mm=500, eph_cm=80, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert src == "odometry" and c == pytest.approx(np.array([[0.09, 0.01], [0.01, 0.04]]))
    c, src = position_covariance_m2(
        pose_covariance=None, h_acc_mm=0, eph_cm=150, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert src == "gps_eph" and c == pytest.approx(np.eye(2) * 1.5**2)
    c, src = position_covariance_m2(
        pose_covariance=None, h_acc_mm=0, eph_cm=65535, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert src == "unknown" and c == pytest.approx(np.eye(2) * 4.0)
    c, _ = position_covariance_m2(
        pose_covariance=None, h_acc_mm=1, eph_cm=None, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert c == pytest.approx(np.eye(2) * 0.0025)


def test_odometry_sigma_not_psd_falls_back_and_an_unfloorable_one_is_isotropic() -> None:
    """Found by the hostile-link property test: ODOMETRY xx = yy = 0, xy = 4e13 is not a
    covariance (indefinite), and flooring it gave a singular Σ (the floor's 0.0025 lost next to
    4e13); it now falls back to GPS. A real but extreme ellipse whose floor floats cannot
    represent becomes the isotropic λ_max I that contains it."""
    cov = [0.0] * 21
    cov[1] = 4e13
    c, src = position_covariance_m2(
        pose_covariance=cov, h_acc_mm=500, eph_cm=80, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert src == "gps_h_acc" and c == pytest.approx(np.eye(2) * 0.25)
    cov[0], cov[1], cov[6] = 5e29, 5e29, 5e29  # PSD, eigenvalues 1e30 and 0
    c, src = position_covariance_m2(
        pose_covariance=cov, h_acc_mm=500, eph_cm=80, min_sigma_m=0.05, unknown_sigma_m=2.0
    )
    assert src == "odometry" and np.linalg.eigvalsh(c)[0] > 0.0
    assert c == pytest.approx(np.eye(2) * 1e30)


def test_type_mask_and_px4_modes() -> None:
    assert TYPE_MASK_POSITION_ONLY == 0b0000_1101_1111_1000 == 3576
    assert not TYPE_MASK_POSITION_ONLY & 0b111 and not TYPE_MASK_POSITION_ONLY & 512
    assert PX4_OFFBOARD == 6 << 16
    assert PX4_AUTO_LOITER == (4 << 16) | (3 << 24)
    assert PX4_AUTO_LAND == (4 << 16) | (6 << 24)
    assert px4_decode(px4_custom_mode(4, 2)) == (4, 2)
    assert px4_mode_name(PX4_AUTO_LOITER) == "AUTO_LOITER"


def test_url_parsing() -> None:
    assert parse_url("udpin:0.0.0.0:14540").device == "udpin:0.0.0.0:14540"
    assert parse_url("tcp:127.0.0.1:5760").device == "tcp:127.0.0.1:5760"
    s = parse_url("serial:/dev/ttyACM0:57600")
    assert (s.device, s.baud) == ("/dev/ttyACM0", 57600)
    assert parse_url("serial:/dev/ttyUSB0").baud is None
    for bad in ("sim://x", "udpin:14550", "tcp:host:99999", "serial:"):
        with pytest.raises(ValueError):
            parse_url(bad)
    assert len(signing_key_bytes("pass")) == 32
    assert signing_key_bytes("ab" * 32) == bytes([0xAB] * 32)


def test_config_is_strict() -> None:
    with pytest.raises(ValueError):
        MavlinkConfig.model_validate({"no_such_option": 1})
    with pytest.raises(ValueError):
        MavlinkConfig.model_validate({"swarm_origin_lat_deg": 1.0})
    assert MavlinkConfig().source_system == 255


def test_command_tracker_retries_then_fails_and_reports_refusal() -> None:
    sent: list[int] = []
    t = CommandTracker(
        lambda c, p, conf: sent.append(conf),
        timeout_s=1.5,
        retries=3,
        autopilot_name=lambda: "ArduPilot",
        hint=lambda n, r: "not ready",
    )
    t.submit("arm", 400, (1.0, 0, 0, 0, 0, 0, 0), 0.0)
    now = 0.0
    outcome = None
    while outcome is None:
        now += 0.1
        outcome = t.poll(now)
    assert sent == [0, 1, 2, 3] and not outcome.accepted
    assert 6.0 <= now <= 6.0 + 4 * 0.1 + 1e-9  # (1 + retries) x timeout, polled every 0.1 s
    t.submit("arm", 400, (1.0, 0, 0, 0, 0, 0, 0), 10.0)
    assert t.on_ack(176, m.MAV_RESULT_ACCEPTED, 10.1) is None  # other command
    refused = t.on_ack(400, m.MAV_RESULT_DENIED, 10.2)
    assert refused is not None and refused.error is not None
    assert str(refused.error) == "arm refused by ArduPilot: MAV_RESULT_DENIED (not ready)"


def _cmd(command: int, *params: float) -> object:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return m.MAVLink_command_long_message(1, 1, command, 0, *p)


def _acks(out: list[object]) -> list[tuple[int, int]]:
    return [(a.command, a.result) for a in out if a.get_type() == "COMMAND_ACK"]  # type: ignore[attr-defined]


def test_sim_ardupilot_refusals_and_auto_disarm() -> None:
    clock = ManualClock()
    sim = SimVehicle(SimVehicleParams(autopilot="ardupilot", ready_after_s=2.0))
    sim.handle(_cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), clock.now_s())
    assert _acks(sim.step(0.0)) == [(400, m.MAV_RESULT_FAILED)]
    clock.advance(2.0)
    sim.handle(_cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), clock.now_s())
    sim.handle(_cmd(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0), clock.now_s())
    assert _acks(sim.step(clock.now_s())) == [
        (400, m.MAV_RESULT_ACCEPTED),
        (22, m.MAV_RESULT_FAILED),
    ]
    while clock.now_s() < 11.9:
        clock.advance(0.1)
        sim.step(clock.now_s())
    assert sim.s.armed
    clock.advance(0.3)
    sim.step(clock.now_s())
    assert not sim.s.armed  # DISARM_DELAY: 10 s armed on the ground


def test_sim_px4_offboard_needs_stream_and_loss_failsafe() -> None:
    clock = ManualClock(5.0)
    sim = SimVehicle(SimVehicleParams(autopilot="px4", ready_after_s=0.0), start_s=5.0)
    offboard = _cmd(m.MAV_CMD_DO_SET_MODE, 1.0, 6.0)
    sim.handle(offboard, clock.now_s())
    assert _acks(sim.step(clock.now_s())) == [(176, m.MAV_RESULT_DENIED)]

    def setpoint() -> None:
        sim.handle(
            m.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, m.MAV_FRAME_LOCAL_NED, 3576, 0, 0, -3, 0, 0, 0, 0, 0, 0, 0, 0
            ),
            clock.now_s(),
        )

    for _ in range(4):  # 0.8 s since the first setpoint at 5 Hz: not yet > 1 s
        setpoint()
        clock.advance(0.2)
    sim.handle(offboard, clock.now_s())
    assert _acks(sim.step(clock.now_s())) == [(176, m.MAV_RESULT_DENIED)]
    for _ in range(4):
        setpoint()
        clock.advance(0.2)
    setpoint()
    sim.handle(offboard, clock.now_s())
    sim.handle(_cmd(m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), clock.now_s())
    assert _acks(sim.step(clock.now_s())) == [(176, 0), (400, 0)]
    assert sim.s.custom_mode == PX4_OFFBOARD
    for _ in range(10):
        setpoint()
        clock.advance(0.1)
        sim.step(clock.now_s())
    assert sim.altitude_m > 0.5
    clock.advance(0.9)
    sim.step(clock.now_s())
    assert sim.s.custom_mode == PX4_OFFBOARD
    clock.advance(0.2)
    sim.step(clock.now_s())
    assert sim.s.custom_mode == PX4_AUTO_LOITER  # COM_OF_LOSS_T = 1 s → hold


# ------------------------------------------------------------------ adapter, in process
def _mode_changes(ap: InProcessAutopilot) -> list[str]:
    return [e.mode or "" for e in ap.vehicle.events() if e.kind == "mode_change"]


def test_reference_extrapolates_then_holds() -> None:
    ref = Reference(LocalSetpoint(10.0, 20.0, -5.0, (1.0, -2.0)), time_s=3.0)
    assert ref.at(3.2, hold_after_s=0.5) == LocalSetpoint(10.2, 19.6, -5.0, (1.0, -2.0))
    held = ref.at(9.0, hold_after_s=0.5)  # dead-reckoned 0.5 s, then holds with zero velocity
    assert held == LocalSetpoint(10.5, 19.0, -5.0, (0.0, 0.0))
    still = Reference(LocalSetpoint(1.0, 2.0, -5.0), time_s=0.0)
    assert still.at(100.0, 0.5) == still.setpoint


def test_velocity_feedforward_goes_out_in_ned_with_its_type_mask() -> None:
    assert TYPE_MASK_POSITION_VELOCITY == 0x0DC0 == 3520
    ap = InProcessAutopilot("ardupilot", start_enu_m=(4.0, 3.0))
    ap.fly()
    ap.sent.clear()
    ap.vehicle.send_reference(np.array([5.0, 3.0]), 5.0, np.array([1.0, -0.5]))  # ENU east, north
    ap.vehicle.send_reference(np.array([6.0, 3.0]), 5.0)  # no velocity: position only
    first, second = ap.setpoints()[:2]
    assert first.type_mask == 3520 and (first.vx, first.vy, first.vz) == (-0.5, 1.0, 0.0)
    # the vehicle boots 4 m east, 3 m north of its home: the fallback origin puts home at 0, 0
    assert (first.x, first.y, first.z) == pytest.approx((3.0, 5.0, -5.0), abs=0.1)
    assert second.type_mask == TYPE_MASK_POSITION_ONLY
    fast = InProcessAutopilot("ardupilot", max_feedforward_m_s=2.0)
    fast.fly()
    fast.sent.clear()
    fast.vehicle.send_reference(np.array([0.0, 0.0]), 5.0, np.array([30.0, 40.0]))
    fast.vehicle.send_reference(np.array([np.nan, 0.0]), 5.0)
    (clamped,) = fast.setpoints()
    assert (clamped.vx, clamped.vy) == pytest.approx((1.6, 1.2))
    counters = fast.vehicle.counters()
    assert counters["feedforward_clamped"] == 1 and counters["bad_references"] == 1


def test_stream_keeps_sending_while_the_caller_is_silent() -> None:
    ap = InProcessAutopilot("px4")
    ap.fly()
    ap.vehicle.send_reference(np.array([0.0, 0.0]), 5.0, np.array([0.0, 1.0]))
    ap.sent.clear()
    ap.run(2.0)  # polled (the I/O thread's job), but no new reference for 2 s
    ys = [m.x for m in ap.setpoints()]  # NED north = ENU y
    assert 18 <= len(ys) <= 22  # 10 Hz stream
    assert ys[0] < ys[4] < max(ys) == pytest.approx(ys[0] + 0.5)  # dead-reckoned 0.5 s, held
    assert ys[-1] == ys[-5]
    assert ap.vehicle.phase == "airborne" and ap.vehicle.takeover_state() is None


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_every_heartbeat_counts_an_unrequested_mode_is_a_takeover(autopilot: str) -> None:
    ap = InProcessAutopilot(autopilot)
    ap.fly()
    guided = ap.vehicle._flavour.guided_mode  # type: ignore[union-attr]
    rtl = px4_custom_mode(Px4MainMode.AUTO, 5) if autopilot == "px4" else int(CopterMode.RTL)
    loiter = PX4_AUTO_LOITER if autopilot == "px4" else int(CopterMode.LOITER)
    # a burst queued while the agent was busy: hold, RTL, then back in GUIDED/OFFBOARD; only
    # the last HEARTBEAT of the batch is GUIDED/OFFBOARD, but every one is seen, in order
    for mode in (loiter, rtl, guided):
        hb = m.MAVLink_heartbeat_message(
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4 if autopilot == "px4" else 3, 129, mode, 4, 3
        )
        ap.link.deliver(hb)
    ap.model.override_mode(rtl, "GCS Failsafe")
    ap.step()
    v = ap.vehicle
    takeover = v.takeover_state()
    assert takeover is not None and takeover.policy == "wait_for_operator"
    first = "AUTO_LOITER" if autopilot == "px4" else "LOITER"
    assert first in takeover.cause  # the first HEARTBEAT the adapter did not ask for
    assert _mode_changes(ap)[-3:] == [
        first,
        "AUTO_RTL" if autopilot == "px4" else "RTL",
        "OFFBOARD" if autopilot == "px4" else "GUIDED",
    ]
    assert takeover.mode == _mode_changes(ap)[-1]  # follows the autopilot's mode
    assert v.phase == "failsafe" and v.counters()["takeovers"] == 1
    assert any("took over" in w and "waiting for the operator" in w for w in v.warnings())
    kinds = [e.kind for e in v.drain_events()]
    assert "takeover" in kinds and v.drain_events() == []
    est = v.estimate()
    assert est is not None and not est.healthy
    ap.sent.clear()
    ap.run(2.0, each=lambda: v.send_reference(np.array([3.0, 0.0]), 5.0))
    assert ap.setpoints() == [] and v.counters()["setpoints_dropped"] >= 90
    assert v.phase == "failsafe"  # the autopilot stays in charge until the operator acts
    v.hold()  # what a stopping agent does: must not override the autopilot's failsafe
    ap.run(0.5)
    assert v.phase == "failsafe" and any("hold ignored" in w for w in v.warnings())
    assert not [m for m in ap.sent if m.get_type() == "COMMAND_LONG" and m.command == 176]
    v.takeoff(5.0)  # the operator resumes formation flight
    ap.run(10.0, until=lambda: v.phase == "airborne")
    est = v.estimate()
    assert est is not None and est.healthy and v.takeover_state() is None


def test_reenter_policy_brings_ardupilot_back_to_guided() -> None:
    ap = InProcessAutopilot("ardupilot", reenter_on_failsafe=True)
    ap.fly()
    ap.model.override_mode(int(CopterMode.RTL), "GCS Failsafe")
    ap.run(3.0, until=lambda: ap.vehicle.takeover_state() is not None)
    takeover = ap.vehicle.takeover_state()
    assert takeover is not None and takeover.policy == "reenter"
    assert takeover.autopilot_text == "GCS Failsafe"
    ap.run(5.0, until=lambda: ap.vehicle.phase == "airborne")
    assert ap.model.s.custom_mode == CopterMode.GUIDED
    kinds = [e.kind for e in ap.vehicle.events()]
    assert kinds.index("takeover") < kinds.index("reentered")
    assert ap.vehicle.counters()["reentries"] == 1


def test_reenter_policy_never_leaves_a_landing() -> None:
    ap = InProcessAutopilot("ardupilot", reenter_on_failsafe=True)
    ap.fly()
    ap.model.override_mode(int(CopterMode.LAND), "Battery failsafe")
    ap.run(30.0, until=lambda: ap.vehicle.phase == "landed")
    commands = [m.command for m in ap.sent if m.get_type() == "COMMAND_LONG"]
    assert m.MAV_CMD_DO_SET_MODE not in commands[-20:]
    assert [e.kind for e in ap.vehicle.events()][-1] == "landed"


def test_px4_stream_gap_is_a_takeover_before_the_heartbeat_says_so() -> None:
    ap = InProcessAutopilot("px4")
    ap.fly()
    changes = len(_mode_changes(ap))
    ap.run(1.5, poll=False)  # the whole adapter stalled (the process was stopped)
    ap.sent.clear()
    # the planner's first call after the stall must not feed PX4 (it would re-enter OFFBOARD)
    ap.vehicle.send_reference(np.array([0.0, 0.0]), 5.0)
    assert ap.setpoints() == []
    takeover = ap.vehicle.takeover_state()
    assert takeover is not None and "COM_OF_LOSS_T" in takeover.cause
    assert ap.vehicle.counters()["stalls"] == 1
    assert len(_mode_changes(ap)) == changes  # no HEARTBEAT has said so yet
    ap.sent.clear()
    ap.run(3.0)
    assert ap.setpoints() == []  # nothing streamed: PX4's failsafe stays in charge
    assert ap.model.s.custom_mode == PX4_AUTO_LOITER and _mode_changes(ap)[-1] == "AUTO_LOITER"


def test_px4_reenter_policy_resumes_by_streaming() -> None:
    ap = InProcessAutopilot("px4", reenter_on_failsafe=True)
    ap.fly()
    ap.vehicle.send_reference(np.array([1.0, 1.0]), 5.0)
    ap.run(1.5, poll=False)
    ap.run(3.0, until=lambda: ap.vehicle.phase == "airborne")
    assert ap.model.s.custom_mode == PX4_OFFBOARD
    assert [e.kind for e in ap.vehicle.events()].count("reentered") == 1


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_airborne_means_following_and_a_reference_after_hold_resumes(autopilot: str) -> None:
    """`estimate().airborne` (what the node starts formation flight and its planned join on) is
    False during the take-off climb, when the adapter drops references; after `hold()` the
    next reference (the node's `activate`) flies the drone again, without a takeoff()."""
    ap = InProcessAutopilot(autopilot)
    v = ap.vehicle
    ap.run(5.0, until=lambda: v.phase == "ready")
    v.takeoff(5.0)

    def climbing_high() -> bool:
        e = v.estimate()
        return v.phase == "taking_off" and e is not None and e.altitude_m > 3.0

    ap.run(20.0, until=climbing_high)  # in the air for seconds: its landed state says so
    climbing = v.estimate()
    assert climbing is not None and climbing.armed and not climbing.airborne
    ap.run(30.0, until=lambda: v.phase == "airborne")
    est = v.estimate()
    assert est is not None and est.airborne
    here = est.position_m.copy()
    v.hold()
    ap.run(1.0)
    assert v.phase == "holding"
    if autopilot == "px4":
        assert ap.model.s.custom_mode == PX4_AUTO_LOITER
    goal = here + np.array([4.0, 0.0])

    def there() -> bool:
        e = v.estimate()
        return e is not None and float(np.hypot(*(e.position_m - goal))) < 0.3

    ap.run(30.0, until=there, each=lambda: v.send_reference(goal, 5.0))
    assert v.phase == "airborne" and v.takeover_state() is None
    assert [e.text for e in v.events() if e.kind == "operator"][-1].startswith(
        "formation reference after a hold"
    )
    if autopilot == "px4":
        assert ap.model.s.custom_mode == PX4_OFFBOARD


def test_px4_refused_offboard_is_retried_after_streaming_again() -> None:
    # 0.5 s of stream before the switch: PX4 (> 1 s) refuses the first one
    ap = InProcessAutopilot("px4", px4_stream_before_offboard_s=0.5)
    ap.fly()
    assert ap.model.s.custom_mode == PX4_OFFBOARD and ap.model.s.armed
    assert ap.vehicle.counters()["mode_refusals"] == 1
    refused = [e for e in ap.vehicle.events() if e.kind == "mode_refused"]
    assert len(refused) == 1 and "attempt 2 of 3" in refused[0].text
    assert ap.vehicle.last_error is None


def test_px4_refused_offboard_is_an_error_once_the_attempts_are_used() -> None:
    ap = InProcessAutopilot("px4", px4_stream_before_offboard_s=0.5, offboard_attempts=1)
    ap.vehicle.takeoff(5.0)
    ap.run(10.0, until=lambda: ap.vehicle.phase == "error")
    assert ap.vehicle.counters()["mode_refusals"] == 0
    assert ap.vehicle.last_error is not None and "DENIED" in ap.vehicle.last_error
    assert not ap.model.s.armed


def test_px4_stream_gap_restarts_the_stream_before_offboard() -> None:
    ap = InProcessAutopilot("px4")
    ap.vehicle.takeoff(5.0)
    ap.run(10.0, until=lambda: ap.vehicle.phase == "streaming")
    ap.run(1.0)
    ap.run(0.6, poll=False)  # the host stalls: a gap in the stream PX4 counts
    ap.run(30.0, until=lambda: ap.vehicle.phase == "airborne")
    assert ap.vehicle.counters()["mode_refusals"] == 0  # the switch waited for a new > 1 s
