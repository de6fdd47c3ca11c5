"""A stand-in for an agent process in the SITL tests: one `MavlinkVehicle` flown through a plan.

    python -m tests.system.pilot '{"url": "...", "options": {...}, "steps": [...]}'

It runs in its own process so a test can stop it (SIGSTOP) exactly like a stalled agent. It
ticks at 10 Hz like the planner: the reference advances by v·Δt per tick (a stalled planner's
reference does not jump when it resumes), and goes out through `send_reference` with the
velocity as feed-forward when the step asks for it. Every line on stdout is one JSON object
with `t` = the host's monotonic clock (shared with the test): the adapter's events as they are
drained, `takeover` lines whenever `Vehicle.takeover()` (what an agent node reacts to) changes,
`pause_me` markers, per-leg samples and a final summary.

Steps: {"takeoff": alt}, {"leg": [ve, vn], "seconds": T, "feedforward": bool,
"pause_at_s": s (optional), "clock": "autopilot" (optional, `Pilot.leg`), "name": str},
{"hover": seconds}, {"resume": timeout_s} (the operator's resume after a takeover:
`takeoff()` again), {"hold": seconds} (`hold()`, no references; the next leg's resume
formation flight, as the agent node's `activate` does), {"reenter": bool} (the takeover policy
from now on), {"land": timeout_s}.
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import numpy as np

from swarmform.runtime.clock import WallClock
from swarmform.vehicles.base import VehicleContext
from swarmform.vehicles.mavlink import MavlinkConfig, MavlinkVehicle, open_mavlink_vehicle

RATE_HZ = 10.0


def emit(kind: str, **data: Any) -> None:
    print(json.dumps({"t": time.monotonic(), "kind": kind, **data}), flush=True)


class Pilot:
    def __init__(self, vehicle: MavlinkVehicle, clock: WallClock) -> None:
        self.v = vehicle
        self.clock = clock
        self.ref: np.ndarray | None = None
        self.alt_m = 5.0
        self.next_s = clock.now_s()
        self.takeover: str | None = None

    def tick(self) -> None:
        """One 10 Hz tick: poll, report new events, sleep to the next deadline."""
        self.v.poll(self.clock.now_s())
        for event in self.v.drain_events():
            emit(
                "event",
                event=event.kind,
                text=event.text,
                mode=event.mode,
                event_t=event.time_s,
                autopilot_t=event.autopilot_time_s,
            )
        takeover = self.v.takeover()
        if takeover != self.takeover:
            self.takeover = takeover
            emit("takeover", reason=takeover)
        self.next_s += 1.0 / RATE_HZ
        now_s = self.clock.now_s()
        if self.next_s < now_s:
            self.next_s = now_s  # after a stall: carry on, do not burst
        self.clock.sleep_until(self.next_s)

    def wait(self, what: str, until: Any, timeout_s: float) -> None:
        deadline = self.clock.now_s() + timeout_s
        while not until():
            if self.clock.now_s() > deadline:
                emit("timeout", what=what, status=self.v.status(), warnings=self.v.warnings())
                raise SystemExit(3)
            if self.ref is not None:
                self.v.send_reference(self.ref, self.alt_m)
            self.tick()
        emit(what, status=self.v.status())

    def position(self) -> np.ndarray:
        est = self.v.estimate()
        assert est is not None
        return est.position_m

    def autopilot_time_s(self) -> float | None:
        value = self.v.status().get("autopilot_time_s")
        return float(value) if isinstance(value, float) else None

    def leg(self, step: dict[str, Any]) -> None:
        """`"clock": "autopilot"`: the reference advances by v·Δt of the autopilot's own clock
        (its LOCAL_POSITION_NED time_boot_ms), so it moves at v for the vehicle even when a
        loaded machine slows a lockstep SITL below real time (PX4 SIH: down to ~0.8×)."""
        assert self.ref is not None
        velocity = np.asarray(step["leg"], dtype=np.float64)
        feedforward = bool(step.get("feedforward", False))
        on_autopilot_clock = step.get("clock") == "autopilot"
        pause_at_s = step.get("pause_at_s")
        samples: list[list[float]] = []
        ticks = round(float(step["seconds"]) * RATE_HZ)
        autopilot_s = self.autopilot_time_s()
        for k in range(ticks):
            if pause_at_s is not None and k == round(float(pause_at_s) * RATE_HZ):
                emit("pause_me", name=step.get("name", "leg"))
                time.sleep(0.3)  # the test stops us within this
            dt_s = 1.0 / RATE_HZ
            now_autopilot_s = self.autopilot_time_s()
            if on_autopilot_clock and autopilot_s is not None and now_autopilot_s is not None:
                dt_s = min(max(now_autopilot_s - autopilot_s, 0.0), 0.5)
            autopilot_s = now_autopilot_s
            self.ref = self.ref + velocity * dt_s
            self.v.send_reference(self.ref, self.alt_m, velocity if feedforward else None)
            est = self.v.estimate()
            if est is not None:
                samples.append(
                    [
                        time.monotonic(),
                        *map(float, self.ref),
                        *map(float, est.position_m),
                        float(est.altitude_m),
                        self.clock.now_s(),
                        float(est.time_s),
                        math.nan if now_autopilot_s is None else now_autopilot_s,
                    ]
                )
            self.tick()
        emit(
            "leg",
            name=step.get("name", "leg"),
            feedforward=feedforward,
            velocity=list(map(float, velocity)),
            samples=samples,
        )

    def hover(self, seconds: float) -> None:
        deadline = self.clock.now_s() + seconds
        while self.clock.now_s() < deadline:
            if self.ref is not None:
                self.v.send_reference(self.ref, self.alt_m)
            self.tick()


def main() -> int:
    plan = json.loads(sys.argv[1])
    clock = WallClock()
    ctx = VehicleContext(
        agent_id=plan.get("id", "pilot"),
        clock=clock,
        initial_position_m=np.zeros(2),
        altitude_m=5.0,
        rate_hz=RATE_HZ,
        options=MavlinkConfig.model_validate(plan.get("options", {})),
    )
    vehicle = open_mavlink_vehicle(plan["url"], ctx)
    deadline = clock.now_s() + 20.0
    while True:
        try:
            vehicle.start()
            break
        except OSError:
            if clock.now_s() > deadline:
                raise
            clock.sleep_until(clock.now_s() + 0.3)
    pilot = Pilot(vehicle, clock)
    emit("started")
    try:
        pilot.wait("ready", lambda: vehicle.phase == "ready", 60.0)
        for step in plan["steps"]:
            if "takeoff" in step:
                pilot.alt_m = float(step["takeoff"])
                vehicle.takeoff(pilot.alt_m)
                pilot.wait("airborne", lambda: vehicle.phase == "airborne", 60.0)
                pilot.ref = pilot.position().copy()
            elif "leg" in step:
                pilot.leg(step)
            elif "hover" in step:
                pilot.hover(float(step["hover"]))
            elif "resume" in step:
                vehicle.takeoff(pilot.alt_m)
                pilot.ref = None
                pilot.wait("resumed", lambda: vehicle.phase == "airborne", float(step["resume"]))
                pilot.ref = pilot.position().copy()
            elif "hold" in step:  # the operator's hold: no references until the next leg,
                vehicle.hold()  # whose first one resumes formation flight (the node's activate)
                pilot.ref = None
                pilot.hover(float(step["hold"]))
                emit("held", status=vehicle.status())
                pilot.ref = pilot.position().copy()
            elif "reenter" in step:
                vehicle.set_reenter_on_failsafe(bool(step["reenter"]))
            elif "land" in step:
                vehicle.land()
                pilot.ref = None
                pilot.wait("landed", lambda: vehicle.phase == "landed", float(step["land"]))
        emit(
            "summary",
            status=vehicle.status(),
            counters=vehicle.counters(),
            warnings=vehicle.warnings(),
        )
    finally:
        vehicle.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
