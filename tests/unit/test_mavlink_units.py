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
from swarmform.vehicles.mavlink.link import TYPE_MASK_POSITION_ONLY, parse_url, signing_key_bytes
from swarmform.vehicles.mavlink.modes import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_OFFBOARD,
    px4_custom_mode,
    px4_decode,
    px4_mode_name,
)
from swarmform.vehicles.mavlink.simvehicle import SimVehicle, SimVehicleParams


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
