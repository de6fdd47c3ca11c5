"""Adapter ↔ simvehicle over loopback UDP (real sockets, simvehicle as a real subprocess).

The first wait of each test includes the simvehicle's start-up (a Python process: seconds on a
loaded machine), hence its generous timeout; the later ones time the behaviour itself."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from swarmform.runtime.clock import WallClock
from swarmform.vehicles.base import VehicleContext, VehicleEstimate
from swarmform.vehicles.mavlink import MavlinkConfig, MavlinkVehicle, open_mavlink_vehicle
from swarmform.vehicles.mavlink.modes import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_OFFBOARD,
)
from swarmform.vehicles.mavlink.modes import px4_mode_name as mode_name
from tests.conftest import free_port
from tests.mavlink_helpers import run_for, spin

pytestmark = pytest.mark.integration


@contextmanager
def simvehicle(port: int, *extra: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarmform.apps.simvehicle",
            "--listen",
            f"udpin:127.0.0.1:{port}",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def sim_counters(proc: subprocess.Popen[str]) -> dict[str, int]:
    proc.terminate()
    out, _ = proc.communicate(timeout=5)
    assert proc.returncode == 0
    line = [ln for ln in out.splitlines() if ln.startswith("{")][-1]
    counters: dict[str, int] = json.loads(line)["counters"]
    return counters


def adapter(port: int, **options: object) -> tuple[MavlinkVehicle, WallClock]:
    clock = WallClock()
    ctx = VehicleContext(
        agent_id="a0",
        clock=clock,
        initial_position_m=np.array([10.0, -4.0]),
        altitude_m=5.0,
        rate_hz=20.0,
        options=MavlinkConfig.model_validate(options),
    )
    vehicle = open_mavlink_vehicle(f"udpout:127.0.0.1:{port}", ctx)
    vehicle.start()
    return vehicle, clock


def est(vehicle: MavlinkVehicle) -> VehicleEstimate:
    e = vehicle.estimate()
    assert e is not None
    return e


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_full_flight(autopilot: str) -> None:
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--autopilot", autopilot, "--ready-after", "1.0", "--start-enu", "2,3"):
        v, clock = adapter(port)
        try:
            spin(v, clock, lambda: v.phase == "ready", 30.0)
            e = v.estimate()
            assert e is not None and e.healthy and not e.armed
            np.testing.assert_allclose(e.position_m, [10.0, -4.0], atol=0.1)  # fallback origin
            v.takeoff(5.0)
            spin(v, clock, lambda: v.phase == "airborne", 20.0)
            e = v.estimate()
            assert e is not None and e.armed and e.airborne
            assert abs(e.altitude_m - 5.0) < 0.35
            goal = np.array([13.0, -2.0])
            spin(
                v,
                clock,
                lambda: bool(
                    np.linalg.norm(est(v).position_m - goal) < 0.3
                    and abs(est(v).altitude_m - 6.0) < 0.3
                ),
                10.0,
                each=lambda: v.send_reference(goal, 6.0),
            )
            if autopilot == "px4":
                assert v.covariance_source == "odometry"
            else:
                assert v.covariance_source == "gps_h_acc"
                np.testing.assert_allclose(est(v).covariance_m2, np.eye(2) * 0.25)
            assert v.setpoint_rtt_s(), "simvehicle echoes time_boot_ms"
            v.land()
            spin(v, clock, lambda: v.phase == "landed", 20.0)
            assert not est(v).armed
        finally:
            v.close()


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_hold_then_a_reference_resumes(autopilot: str) -> None:
    """What the agent node does on `hold` and then `activate`: hold(), no references while
    holding, then references again (no takeoff()): the airborne vehicle follows them."""
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--autopilot", autopilot, "--ready-after", "0.5"):
        v, clock = adapter(port)
        try:
            v.takeoff(3.0)
            spin(v, clock, lambda: v.phase == "airborne", 20.0)
            held = est(v).position_m.copy()
            v.hold()
            assert v.phase == "holding"
            run_for(v, clock, 1.5)  # the node sends nothing while it holds
            assert np.linalg.norm(est(v).position_m - held) < 0.3
            assert est(v).airborne and v.phase == "holding"
            if autopilot == "px4":
                assert v.custom_mode == PX4_AUTO_LOITER
            v.drain_events()
            far = held + np.array([5.0, 0.0])
            spin(
                v,
                clock,
                lambda: bool(np.linalg.norm(est(v).position_m - far) < 0.3),
                10.0,
                each=lambda: v.send_reference(far, 3.0),
            )
            assert v.phase == "airborne" and est(v).armed
            (resumed,) = [e for e in v.drain_events() if e.kind == "operator"]
            assert "after a hold" in resumed.text
            if autopilot == "px4":
                assert v.custom_mode == PX4_OFFBOARD and "OFFBOARD" in resumed.text
            assert v.takeover_state() is None and v.counters()["takeovers"] == 0
        finally:
            v.close()


def test_heartbeat_loss_marks_unhealthy() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--ready-after", "0.5") as proc:
        v, clock = adapter(port, link_lost_after_s=1.0)
        try:
            spin(v, clock, lambda: v.phase == "ready", 30.0)
            os.kill(proc.pid, signal.SIGSTOP)
            stopped_s = clock.now_s()
            spin(v, clock, lambda: not est(v).healthy, 3.0)
            assert clock.now_s() - stopped_s < 1.0 + 1.2
            assert v.counters()["link_lost_events"] == 1
            os.kill(proc.pid, signal.SIGCONT)
            spin(v, clock, lambda: est(v).healthy, 5.0)
        finally:
            v.close()


def test_stream_keeps_px4_in_offboard_while_the_caller_stalls() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--autopilot", "px4", "--ready-after", "0.5"):
        v, clock = adapter(port)
        try:
            v.takeoff(3.0)
            spin(v, clock, lambda: v.phase == "airborne", 20.0)
            streamed = v.counters()["streamed_setpoints"]
            clock.sleep_until(clock.now_s() + 2.5)  # a planner tick 2.5 s late: no poll at all
            v.poll(clock.now_s())
            assert v.custom_mode == PX4_OFFBOARD and v.phase == "airborne"
            assert v.takeover_state() is None and est(v).healthy
            assert v.counters()["streamed_setpoints"] - streamed >= 20  # the I/O thread, 10 Hz
        finally:
            v.close()


@pytest.mark.parametrize("action,mode", [("hold", PX4_AUTO_LOITER), ("land", PX4_AUTO_LAND)])
def test_px4_offboard_loss_is_reported_and_left_to_px4(action: str, mode: int) -> None:
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(
        port, "--autopilot", "px4", "--ready-after", "0.5", "--offboard-loss-action", action
    ):
        v, clock = adapter(port, io_thread=False)
        try:
            v.takeoff(3.0)
            spin(v, clock, lambda: v.phase == "airborne", 20.0)
            clock.sleep_until(clock.now_s() + 1.6)  # the whole adapter stalls > COM_OF_LOSS_T
            v.poll(clock.now_s())
            takeover = v.takeover_state()
            assert takeover is not None  # whichever it learnt first: its own gap or the HEARTBEAT
            assert "COM_OF_LOSS_T" in takeover.cause or mode_name(mode) in takeover.cause
            assert v.phase == "failsafe" and not est(v).healthy
            assert any("took over" in w for w in v.warnings())
            spin(v, clock, lambda: v.custom_mode == mode, 3.0)
            assert [e.mode for e in v.events() if e.kind == "mode_change"][-1] == mode_name(mode)
            if action == "land":
                spin(v, clock, lambda: v.phase == "landed", 20.0)
                return
            run_for(v, clock, 1.5, each=lambda: v.send_reference(np.zeros(2), 3.0))
            assert v.custom_mode == mode  # nothing streamed: PX4 stays in its failsafe
            v.takeoff(3.0)  # the operator resumes
            spin(v, clock, lambda: v.phase == "airborne" and est(v).healthy, 10.0)
        finally:
            v.close()


def test_arm_refused_before_ready_is_reported() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--autopilot", "ardupilot", "--ready-after", "600"):
        v, clock = adapter(port, skip_readiness_check=True, require_gps=False)
        try:
            spin(v, clock, lambda: v.phase == "ready" and v.estimate() is None, 30.0)
            v.takeoff(5.0)
            spin(v, clock, lambda: v.phase == "error", 10.0)
            assert v.last_error is not None
            assert v.last_error.startswith("set_mode refused by ArduPilot: MAV_RESULT_FAILED")
            assert "requires position" in v.last_error
        finally:
            v.close()


def test_garbage_and_unknown_messages_are_counted() -> None:
    port = free_port(socket.SOCK_DGRAM)
    listen = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--ready-after", "0.5"):
        clock = WallClock()
        ctx = VehicleContext(
            agent_id="a0", clock=clock, initial_position_m=np.zeros(2), altitude_m=5.0, rate_hz=20.0
        )
        v = open_mavlink_vehicle(f"udpout:127.0.0.1:{port}", ctx)
        v.start()
        # a second adapter-side socket: the adapter listens too (udpin) for the garbage sender
        w = open_mavlink_vehicle(f"udpin:127.0.0.1:{listen}", ctx)
        w.start()
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            rng = np.random.default_rng(1)
            # an unknown message id (0xFFFFFF is not in ardupilotmega): valid v2 framing, bad id
            unknown = bytes([0xFD, 1, 0, 0, 0, 7, 1, 0xFF, 0xFF, 0xFF, 0x42, 0x00, 0x00])
            for _ in range(20):
                raw.sendto(bytes(rng.integers(0, 253, 40, dtype=np.uint8)), ("127.0.0.1", listen))
                raw.sendto(unknown, ("127.0.0.1", listen))
            spin(
                w,
                clock,
                lambda: w.counters()["bad_data"] >= 20 and w.counters()["unknown"] >= 1,
                5.0,
            )
            spin(v, clock, lambda: v.phase == "ready", 30.0)
        finally:
            raw.close()
            v.close()
            w.close()


def test_signing_refuses_unsigned_both_ways() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--ready-after", "0.5", "--signing-key", "swarm secret") as proc:
        # unsigned adapter: it can hear the (signed) vehicle, but its traffic is refused
        v, clock = adapter(port, command_retries=0, command_timeout_s=0.5)
        try:
            spin(v, clock, lambda: v.phase == "ready", 30.0)
            for _ in range(10):
                v.send_reference(np.array([11.0, -4.0]), 5.0)
            v.takeoff(5.0)
            spin(v, clock, lambda: v.phase == "error", 10.0)
            assert v.last_error is not None and "not acknowledged" in v.last_error
        finally:
            v.close()
        counters = sim_counters(proc)
        assert counters["unsigned_refused"] >= 10
        assert counters["setpoints"] == 0 and counters["commands"] == 0
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--ready-after", "0.5"):
        # signed adapter, unsigned vehicle: nothing from the vehicle is accepted
        v, clock = adapter(port, signing_key="swarm secret")
        try:
            spin(v, clock, lambda: v.counters()["unsigned_refused"] > 20, 30.0)
            assert v.phase == "connecting" and v.estimate() is None
        finally:
            v.close()
    port = free_port(socket.SOCK_DGRAM)
    with simvehicle(port, "--ready-after", "0.5", "--signing-key", "swarm secret"):
        v, clock = adapter(port, signing_key="swarm secret")
        try:
            v.takeoff(2.0)
            spin(v, clock, lambda: v.phase == "airborne", 15.0)
            assert v.counters()["unsigned_refused"] == 0
        finally:
            v.close()
