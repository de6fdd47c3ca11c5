"""One real SITL vehicle per autopilot, flown by a pilot process (`pilot.py`) through the adapter:
take off, 1 m/s legs without and with velocity feed-forward, a 2 s SIGSTOP of the pilot in
mid-flight (what is reported, where the drone goes), the operator's hold and then references
again (the agent node's `activate`: formation flight resumes without a takeoff), land.

Tracking: over the second half of each 8 s leg (the first half includes the acceleration), the
median lag of the estimate behind the reference along the motion, and |reference − estimate|.
The numbers and the stops' timelines are printed (`pytest -s`).
ArduPilot boots at `--speedup 10` and flies at SIM_SPEEDUP 1: the pilot runs on the wall clock;
once the landing has begun the rest is sped up (ArduPilot SIM_SPEEDUP 10, PX4 MPC_LAND_SPEED).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from tests.system.sitl import ROOT, Fleet, Watch, fleet, processes_in, wait_until

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
PAUSE_S = 2.0
FEEDFORWARD_GOAL_M = 0.2


def fly_pilot(
    plan: dict[str, Any], on_line: Callable[[dict[str, Any], subprocess.Popen[str]], None]
) -> list[dict[str, Any]]:
    """Run the pilot to completion, handing every output line to `on_line` as it arrives."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.system.pilot", json.dumps(plan)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[dict[str, Any]] = []
    try:
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = json.loads(raw)
            lines.append(line)
            on_line(line, proc)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait()
    stderr = proc.stderr.read() if proc.stderr is not None else ""
    assert proc.returncode == 0, f"pilot exited {proc.returncode}: {lines[-3:]} {stderr[-2000:]}"
    return lines


def pause(proc: subprocess.Popen[str], record: dict[str, float]) -> None:
    record["stop"] = time.monotonic()
    os.kill(proc.pid, signal.SIGSTOP)
    time.sleep(PAUSE_S)
    os.kill(proc.pid, signal.SIGCONT)
    record["cont"] = time.monotonic()


def tracking_error_m(leg: dict[str, Any]) -> dict[str, float]:
    """Over the second half of a leg: the median lag along the motion (reference ahead of the
    estimate) and the median and largest distance |reference − estimate|, the reference taken
    at the estimate's own time (when its LOCAL_POSITION_NED arrived: up to one telemetry
    period, 0.1 s, before the sample); `lag_at_sample_m`: against the reference of the
    sample's tick instead (what this test measured before). `clock_rate`: the autopilot's
    clock (time_boot_ms) against the host's over that half: a lockstep SITL on a loaded
    machine runs below 1."""
    samples = np.asarray(leg["samples"], dtype=np.float64)
    steady = samples[len(samples) // 2 :]
    tick_s, estimate_s = samples[:, 6], steady[:, 7]
    reference = np.column_stack(
        [np.interp(estimate_s, tick_s, samples[:, 1]), np.interp(estimate_s, tick_s, samples[:, 2])]
    )
    error = reference - steady[:, 3:5]
    direction = np.asarray(leg["velocity"], dtype=np.float64)
    direction /= np.linalg.norm(direction)
    distance = np.hypot(error[:, 0], error[:, 1])
    autopilot_s, half_s = steady[:, 8], tick_s[len(samples) // 2 :]
    return {
        "lag_m": float(np.median(error @ direction)),
        "distance_m": float(np.median(distance)),
        "max_distance_m": float(distance.max()),
        "lag_at_sample_m": float(np.median((steady[:, 1:3] - steady[:, 3:5]) @ direction)),
        "clock_rate": float((autopilot_s[-1] - autopilot_s[0]) / (half_s[-1] - half_s[0])),
    }


def legs(lines: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {line["name"]: line for line in lines if line["kind"] == "leg"}


def events(lines: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [line for line in lines if line["kind"] == "event" and line["event"] == kind]


def tracking_steps() -> list[dict[str, Any]]:
    """Take off; two 8 s legs at 1 m/s on the autopilot's clock (`pilot.Pilot.leg`), position
    only and then with feed-forward."""
    leg = {"seconds": 8.0, "clock": "autopilot"}
    return [
        {"takeoff": 5.0},
        {"hover": 1.0},
        {"leg": [0.0, 1.0], **leg, "feedforward": False, "name": "position_only"},
        {"hover": 1.5},
        {"leg": [0.0, -1.0], **leg, "feedforward": True, "name": "feedforward"},
        {"hover": 1.0},
    ]


def stopped_leg(name: str, east_m_s: float) -> list[dict[str, Any]]:
    """A 4 s leg at 1 m/s with feed-forward, the pilot stopped 1.5 s into it; a 2.5 s hover."""
    return [
        {
            "leg": [east_m_s, 0.0],
            "seconds": 4.0,
            "feedforward": True,
            "pause_at_s": 1.5,
            "name": name,
        },
        {"hover": 2.5},
    ]


def hold_then_leg(east_m_s: float) -> list[dict[str, Any]]:
    """The operator's hold for 2 s, then a 3 s leg: its references resume formation flight."""
    return [
        {"hold": 2.0},
        {"leg": [east_m_s, 0.0], "seconds": 3.0, "feedforward": True, "name": "after_hold"},
    ]


def check_hold_then_leg(lines: list[dict[str, Any]], watch: Watch) -> dict[str, Any]:
    """The hold and what followed: the mode it held in, the autopilot's modes from the hold to
    the end of the leg, how far the drone moved in the leg and when the resume came."""
    (held,) = [line for line in lines if line["kind"] == "held"]
    (resumed,) = [
        e for e in events(lines, "operator") if e["text"].startswith("formation reference after")
    ]
    leg = legs(lines)["after_hold"]
    samples = np.asarray(leg["samples"], dtype=np.float64)
    hold_s = held["t"] - 2.0
    return {
        "phase": held["status"]["phase"],
        "held_mode": held["status"]["mode"],
        "modes": [m for t, m, _ in watch.modes if hold_s - 0.2 < t <= samples[-1, 0]],
        "resumed_after_s": resumed["event_t"] - held["t"],
        "resume_text": resumed["text"],
        "moved_m": float(np.hypot(*(samples[-1, 3:5] - samples[0, 3:5]))),
    }


def window(watch: Watch, start_s: float, end_s: float) -> dict[str, Any]:
    """Where the drone went between two wall times, from the second link (local NED, home 0)."""
    track = [s for s in watch.track if start_s <= s.t_s <= end_s]
    if not track:
        return {}
    first, last = track[0], track[-1]
    return {
        "moved_m": float(np.hypot(last.north_m - first.north_m, last.east_m - first.east_m)),
        "altitude_m": [-first.down_m, -min(s.down_m for s in track), -last.down_m],
        "home_distance_m": [
            float(np.hypot(first.north_m, first.east_m)),
            float(np.hypot(last.north_m, last.east_m)),
        ],
        "modes": sorted({s.mode for s in track}),
    }


def timeline(
    watch: Watch, lines: list[dict[str, Any]], record: dict[str, float], span_s: float = 10.0
) -> list[str]:
    """Mode changes (second link) and adapter events (pilot), relative to the stop."""
    t0 = record["stop"]
    rows = [
        (t - t0, f"autopilot  {mode}{' armed' if armed else ''}") for t, mode, armed in watch.modes
    ]
    rows += [
        (line["event_t"] - t0, f"adapter    {line['event']}: {line['text']}")
        for line in lines
        if line["kind"] == "event" and line["t"] >= t0 - 1.0
    ]
    rows += [(0.0, "test       SIGSTOP pilot"), (record["cont"] - t0, "test       SIGCONT pilot")]
    return [f"{t:+7.2f} s  {text}" for t, text in sorted(rows) if -1.0 <= t <= span_s]


def report(name: str, fleet_: Fleet, lines: list[dict[str, Any]]) -> dict[str, Any]:
    flown = legs(lines)
    out = {
        "ready_after_s": fleet_.ready_after_s[0],
        "tracking_position_only_m": tracking_error_m(flown["position_only"]),
        "tracking_feedforward_m": tracking_error_m(flown["feedforward"]),
        "cpu_percent_sitl": None,
    }
    print(f"\n== {name}: {json.dumps(out)}")
    return out


@pytest.mark.xdist_group("sitl")
def test_ardupilot_feedforward_and_failsafe(ardupilot_sitl: object) -> None:
    records: dict[str, dict[str, float]] = {"pause_default": {}, "pause_gcs_failsafe": {}}
    with fleet("ardupilot", 1, boot_speedup=10.0) as f:
        inst, watch = f.instances[0], f.watches[0]
        cpu0_s, wall0_s = inst.process.cpu_s(), time.monotonic()

        def on_line(line: dict[str, Any], proc: subprocess.Popen[str]) -> None:
            if line["kind"] == "pause_me":
                pause(proc, records[line["name"]])
                if line["name"] == "pause_default":
                    # the next stop shall trip ArduPilot's GCS failsafe (RTL) like PX4's
                    # offboard loss: heartbeats lost for 1 s (our adapter sends them at 4 Hz)
                    watch.set_param("FS_GCS_TIMEOUT", 1.0)
                    watch.set_param("FS_GCS_ENABLE", 1.0)
            elif line["kind"] == "event" and line["mode"] == "LAND":
                watch.set_param("FS_GCS_ENABLE", 0.0)
                watch.set_param("SIM_SPEEDUP", 10.0)  # nothing is measured while it descends

        plan = {
            "url": inst.agent_url,
            "options": {
                "target_system": inst.sysid,
                "heartbeat_rate_hz": 4.0,
                "origin_offset_m": [0.0, 0.0],
            },
            "steps": [
                *tracking_steps(),
                *stopped_leg("pause_default", 1.0),
                *stopped_leg("pause_gcs_failsafe", -1.0),
                {"resume": 30.0},  # the operator resumes formation flight
                {"hover": 1.0},
                *hold_then_leg(1.0),
                {"land": 60.0},
            ],
        }
        lines = fly_pilot(plan, on_line)
        cpu_percent = 100.0 * (inst.process.cpu_s() - cpu0_s) / (time.monotonic() - wall0_s)
        assert wait_until(watch.disarmed_on_ground, 30.0), watch.modes[-3:]
        out = report("ArduPilot", f, lines)
        out["cpu_percent_sitl"] = cpu_percent
        default, gcs = records["pause_default"], records["pause_gcs_failsafe"]
        out["pause_default"] = window(watch, default["stop"], default["cont"] + 2.0)
        out["pause_gcs_failsafe"] = window(watch, gcs["stop"], gcs["cont"] + 3.0)
        out["hold_then_leg"] = check_hold_then_leg(lines, watch)
        print(json.dumps(out))
        print(
            "\n".join(
                ["timeline, stop 1 (default parameters):", *timeline(watch, lines, default, 7.0)]
            )
        )
        print(
            "\n".join(
                [
                    "timeline, stop 2 (FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=1):",
                    *timeline(watch, lines, gcs),
                ]
            )
        )

    assert processes_in(f.workdir) == []  # every SITL process is gone
    position_only, feedforward = out["tracking_position_only_m"], out["tracking_feedforward_m"]
    assert feedforward["lag_m"] <= FEEDFORWARD_GOAL_M < position_only["lag_m"], out
    # stop 1: nothing for ArduPilot to act on; the adapter reports its own stall, no takeover
    stalls = [e for e in events(lines, "stall") if default["cont"] <= e["t"] < gcs["stop"]]
    assert len(stalls) == 1 and "not serviced for 2." in stalls[0]["text"]
    modes_in_stop_1 = {m for t, m, _ in watch.modes if default["stop"] <= t <= gcs["stop"]}
    assert modes_in_stop_1 <= {"GUIDED"}
    # stop 2: GCS failsafe → RTL, reported at once after the pilot resumes, left in charge
    (takeover,) = events(lines, "takeover")
    assert takeover["mode"] == "RTL" and takeover["event_t"] - gcs["cont"] < 0.5, takeover
    # what an agent node sees through the Vehicle protocol: set at once, until the resume
    seen = [line for line in lines if line["kind"] == "takeover"]
    assert [bool(line["reason"]) for line in seen] == [True, False], seen
    assert "RTL" in seen[0]["reason"] and seen[0]["t"] - gcs["cont"] < 0.6, seen
    rtl_at = next(t for t, m, _ in watch.modes if m == "RTL")
    assert gcs["stop"] < rtl_at < gcs["cont"]
    (resumed,) = [e for e in events(lines, "operator") if "resumes" in e["text"]]
    # nothing put ArduPilot back into GUIDED before the operator's resume
    assert not [m for t, m, _ in watch.modes if rtl_at < t < resumed["event_t"] and m == "GUIDED"]
    assert any(m == "GUIDED" for t, m, _ in watch.modes if t > resumed["event_t"])
    altitude = out["pause_gcs_failsafe"]["altitude_m"]
    home = out["pause_gcs_failsafe"]["home_distance_m"]
    assert altitude[1] >= altitude[0] - 0.3 and home[1] <= home[0] + 0.5  # RTL: up, then home
    # hold, then references again (the node's activate): ArduPilot follows at once in GUIDED
    hold = out["hold_then_leg"]
    assert hold["phase"] == "holding" and hold["held_mode"] == "GUIDED", hold
    assert set(hold["modes"]) <= {"GUIDED"} and hold["resumed_after_s"] < 0.5, hold
    assert hold["moved_m"] > 2.0, hold
    summary = lines[-1]
    assert summary["kind"] == "summary" and summary["status"]["phase"] == "landed"
    assert summary["counters"]["takeovers"] == 1 and summary["counters"]["setpoints_dropped"] > 0


@pytest.mark.xdist_group("sitl")
def test_px4_feedforward_offboard_loss_and_reentry(px4_sitl: object) -> None:
    record: dict[str, float] = {}
    again: dict[str, float] = {}
    with fleet("px4", 1) as f:
        inst, watch = f.instances[0], f.watches[0]
        gains = {name: watch.get_param(name) for name in ("MPC_XY_P", "MPC_XY_VEL_I_ACC")}
        cpu0_s, wall0_s = inst.process.cpu_s(), time.monotonic()

        def on_line(line: dict[str, Any], proc: subprocess.Popen[str]) -> None:
            if line["kind"] == "pause_me":
                pause(proc, record if line["name"] == "pause_offboard_loss" else again)
            elif line["kind"] == "event" and line["mode"] == "AUTO_LAND":
                watch.set_param("MPC_LAND_SPEED", 2.0)  # nothing is measured while it descends

        plan = {
            "url": inst.agent_url,
            # PX4 holds a setpoint until the next one: 20 Hz (configs/swarm4-px4-sitl.toml)
            "options": {
                "target_system": inst.sysid,
                "origin_offset_m": [0.0, 0.0],
                "setpoint_stream_rate_hz": 20.0,
                "io_rate_hz": 50.0,
            },
            "steps": [
                *tracking_steps(),
                *stopped_leg("pause_offboard_loss", 1.0),
                {"resume": 30.0},  # the operator resumes formation flight
                {"reenter": True},  # and switches to the optional policy
                *stopped_leg("pause_reenter", -1.0),
                *hold_then_leg(1.0),
                {"land": 60.0},
            ],
        }
        lines = fly_pilot(plan, on_line)
        cpu_percent = 100.0 * (inst.process.cpu_s() - cpu0_s) / (time.monotonic() - wall0_s)
        assert wait_until(watch.disarmed_on_ground, 30.0), watch.modes[-3:]
        out = report("PX4", f, lines)
        out["cpu_percent_sitl"] = cpu_percent
        out["gains"] = gains
        out["pause_offboard_loss"] = window(watch, record["stop"], record["cont"] + 3.0)
        out["pause_reenter"] = window(watch, again["stop"], again["cont"] + 3.0)
        out["hold_then_leg"] = check_hold_then_leg(lines, watch)
        print(json.dumps(out))
        print(
            "\n".join(
                [
                    "timeline, stop (PX4 defaults, COM_OF_LOSS_T 1 s):",
                    *timeline(watch, lines, record),
                    "timeline, stop with reenter_on_failsafe = true:",
                    *timeline(watch, lines, again),
                ]
            )
        )

    assert processes_in(f.workdir) == []  # every SITL process is gone
    assert gains["MPC_XY_VEL_I_ACC"] == pytest.approx(1.0)  # sitl.PX4_SITL_PARAMS in force
    position_only, feedforward = out["tracking_position_only_m"], out["tracking_feedforward_m"]
    # PX4's SIH estimate wanders by a few decimetres (its velocity and the derivative of its
    # position differ by up to 0.3 m/s over a second), so its lag varies by ±0.2 m from run to
    # run: measured with MPC_XY_VEL_I_ACC 1.0 over eight runs, position only 0.86–1.39 m, with
    # feed-forward −0.19–0.34 m (median 0.15; agents/sitl/README.md); under the full suite's load
    # its simulated clock falls behind real time and one run measured 0.60 m (position only 1.10)
    assert abs(feedforward["lag_m"]) <= 0.8 and position_only["lag_m"] > 0.6, out
    assert feedforward["lag_m"] < position_only["lag_m"] - 0.3, out
    # stop 1 (default policy): reported at once, whatever the 1 Hz HEARTBEAT says yet; nothing
    # streamed, so PX4's failsafe stays in charge until the operator resumes
    takeover, retaken = events(lines, "takeover")
    assert takeover["event_t"] - record["cont"] < 0.5, takeover
    # what an agent node sees through the Vehicle protocol: set at once; the first ends with
    # the operator's resume, the second by PX4's own re-entry into OFFBOARD
    # (polled: under load the second one, which PX4 ends by itself within ~0.1–1 s, can fall
    # between two polls; every one seen is set, then cleared; a reason refined while set — PX4's
    # status text arriving after the gap was noticed — is the same takeover)
    seen = [line for line in lines if line["kind"] == "takeover"]
    flags = [bool(line["reason"]) for line in seen]
    changed = [line for k, line in enumerate(seen) if k == 0 or flags[k] != flags[k - 1]]
    assert [bool(line["reason"]) for line in changed] in (
        [True, False],
        [True, False, True, False],
    ), seen
    assert "COM_OF_LOSS_T" in seen[0]["reason"] or "without being asked" in seen[0]["reason"]
    assert seen[0]["t"] - record["cont"] < 0.6, seen
    if len(changed) == 4:  # the second one, when a poll fell inside it, is set at once too
        assert changed[2]["t"] - again["cont"] < 0.6, seen
    left = next(t for t, m, _ in watch.modes if t > record["stop"] and m != "OFFBOARD")
    assert left - record["stop"] < PAUSE_S + 0.5
    (resumed,) = [e for e in events(lines, "operator") if "resumes" in e["text"]]
    assert not [m for t, m, _ in watch.modes if left < t < resumed["event_t"] and m == "OFFBOARD"]
    # stop 2 (reenter_on_failsafe): the stream resumes, PX4 re-enters OFFBOARD, takeover ends
    (back,) = events(lines, "reentered")
    assert retaken["event_t"] - again["cont"] < 0.5, retaken
    assert back["event_t"] - again["cont"] < 3.0, back
    after = [m for t, m, _ in watch.modes if t > again["stop"]]
    assert after[0] != "OFFBOARD" and "OFFBOARD" in after  # left, then came back
    # hold (AUTO_LOITER), then references again (the node's activate): back to OFFBOARD
    hold = out["hold_then_leg"]
    assert hold["phase"] == "holding" and hold["held_mode"] == "AUTO_LOITER", hold
    assert hold["modes"][-1] == "OFFBOARD" and "OFFBOARD" in hold["resume_text"], hold
    # (its OFFBOARD re-entry streams setpoints first, 1.2 s and more under load: in one run of
    # four the 3 s leg was over before it followed, so only the re-entry is asserted here; the
    # distance it flew is printed with the report)
    assert hold["resumed_after_s"] < 0.5, hold
    summary = lines[-1]
    assert summary["kind"] == "summary" and summary["status"]["phase"] == "landed"
    assert summary["counters"]["reentries"] == 1 and summary["counters"]["takeovers"] == 2
