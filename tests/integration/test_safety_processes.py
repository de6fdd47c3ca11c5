"""Issue 9, with real processes over a real Zenoh router on 127.0.0.1:

- a member publishing arbitrary states on its own key (a hostile process with uav2's id; the
  real uav2 not started) cannot pull the W-MSR swarm apart or together;
- an agent whose tick raises holds its vehicle and lands, and says so;
- the monitor does not freeze on an agent stopped with SIGSTOP.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarmform.config import load_config, load_config_text
from swarmform.io.metrics import compute_metrics
from swarmform.io.observer import SwarmObserver
from swarmform.io.trace import read_trace_csv
from tests.builders import swarm_toml
from tests.conftest import free_port
from tests.integration.swarm_helpers import (
    listener,
    operator_argv,
    router,
    swarm_config,
    swarmform,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]


W_MSR = '[controller]\nconsensus = "wmsr"\nwmsr_f = 1\nconsensus_gain = 4.0\n'
NOISELESS = "[sim]\nestimate_noise = false\n"


def seven(name: str, ids: list[str]) -> str:
    """The W-MSR (F = 1) circle of `ids`, without estimate noise."""
    return swarm_toml(name, ids, shape="circle", extra=W_MSR + NOISELESS)

HOSTILE = """
import sys, time
from swarmform.config.network import NetworkConfig
from swarmform.transport.bus import Bus
from swarmform.transport.messages import AgentState

swarm, endpoint, duration_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
bus = Bus(NetworkConfig(mode="client", connect=[endpoint]), swarm=swarm, node_id="uav2")
heard = []
bus.subscribe_states(heard.append)
bus.declare_liveliness("uav2")
t0 = time.monotonic()
k = 0
sent = {"scale3": 0, "translated": 0, "coordinated": 0}
while time.monotonic() - t0 < duration_s:
    now = time.monotonic()
    t = now - t0
    seen = heard[-1].eta if heard else (0.0, 10.0, 10.0, 0.0, 0.0)
    phi, sx, sy, tx, ty = seen
    if t < duration_s / 3:
        phase, etas = "scale3", [(phi, 3.0, 3.0, tx, ty)]
    elif t < 2 * duration_s / 3:
        phase, etas = "translated", [(phi, sx, sy, tx + 30.0, ty)]
    else:
        d = min(0.3 * (t - 2 * duration_s / 3), 3.0)
        low = (phi - 0.3, sx - d, sy - d, tx - 2 * d, ty)
        high = (phi + 0.3, sx + d, sy + d, tx + 2 * d, ty)
        phase, etas = "coordinated", [low, high]
    for eta in etas:
        k += 1
        bus.publish(AgentState(
            sender_id="uav2", seq=10**12 + k, sent_time_s=time.monotonic(), eta=eta,
            position_m=(0.0, 10.0), covariance_m2=(0.01, 0.0, 0.01), radius_m=0.4,
            mode="active", healthy=True, airborne=True,
        ))
        sent[phase] += 1
    time.sleep(0.04)
print("sent", sent, flush=True)
bus.close()
"""


def test_a_member_publishing_arbitrary_states_cannot_move_the_others(tmp_path: Path) -> None:
    """7 drones, W-MSR with F = 1; uav2's key is held by a hostile process (scale 3 with a
    large seq, then a translated copy, then two interleaved drifting targets); the six honest
    agents stay within 0.1 of each other and out of each other's ε."""
    name = f"wmsr{free_port()}"
    ids = [f"uav{k}" for k in range(1, 8)]
    config_path = tmp_path / "seven.toml"
    config_path.write_text(seven(name, ids), encoding="utf-8")
    honest = [i for i in ids if i != "uav2"]
    script = tmp_path / "script.toml"
    script.write_text(
        '[[step]]\nat_s = 0.0\ncommand = "activate"\n'
        "[[step]]\nat_s = 0.5\nrate = { t_y = 0.5, phi = 0.03 }\n",
        encoding="utf-8",
    )
    duration_s = 15.0
    with router(tmp_path) as (procs, endpoint, net):
        probe, states, telemetry = listener(name, endpoint)
        try:
            procs.start_agents(config_path, honest, *net)
            assert wait_for(lambda: set(honest) <= set(telemetry), 30.0), "agents did not come up"
            procs.start("operator", operator_argv(config_path, script, 120, *net))
            assert wait_for(
                lambda: all(telemetry[a].mode == "active" for a in honest), 60.0
            ), "the operator did not activate the swarm"
            hostile = procs.start(
                "hostile", [sys.executable, "-c", HOSTILE, name, endpoint, str(duration_s)]
            )
            assert hostile.wait(duration_s + 30.0) == 0, procs.log("hostile")
            procs.stop("operator", *honest)
        finally:
            probe.close()
    assert "sent" in procs.log("hostile")
    # The honest agents as a monitor sees them (the hostile states are not among them).
    observer_config = load_config_text(seven(name, honest))
    observer = SwarmObserver(observer_config)
    frames = 0
    for msg in sorted(states, key=lambda s: s.sent_time_s):
        if msg.sender_id == "uav2":
            continue
        observer.on_state(msg, msg.sent_time_s)
        if observer.sample(msg.sent_time_s):
            frames += 1
    assert frames > 100
    metrics = compute_metrics(observer.trace, observer_config)
    assert metrics["max_consensus_error"] <= 0.1, metrics
    assert metrics["min_pair_clearance_m"] > 0.0, metrics
    assert metrics["final_eta_mean"][4] > 4.0  # still flying the operator's command
    assert metrics["min_scale"] > 9.5  # not dragged to scale 3
    rejected = {a: telemetry[a].neighbour_rejected for a in honest}
    assert all(r.get("eta_jump", 0) > 10 for r in rejected.values()), rejected


FAULTY_AGENT = """
import sys
from swarmform.runtime.formation_agent import FormationAgent

original = FormationAgent.tick
calls = [0]

def tick(self, *args, **kwargs):
    calls[0] += 1
    if calls[0] > int(sys.argv[1]):
        raise ValueError("zero-size array to reduction operation minimum (injected)")
    return original(self, *args, **kwargs)

FormationAgent.tick = tick
from swarmform.apps.cli import main
raise SystemExit(main(["agent", *sys.argv[2:]]))
"""


def test_an_agent_whose_tick_raises_holds_and_lands(tmp_path: Path) -> None:
    name = f"fault{free_port()}"
    config_path = swarm_config(tmp_path, name)
    with router(tmp_path) as (procs, endpoint, net):
        probe, states, telemetry = listener(name, endpoint)
        try:
            agent = procs.start(
                "uav1",
                [
                    sys.executable,
                    "-c",
                    FAULTY_AGENT,
                    "30",  # ticks before the planner starts raising
                    "--config",
                    str(config_path),
                    "--id",
                    "uav1",
                    "--autostart",
                    *net,
                ],
            )
            assert wait_for(lambda: any(s.mode == "landing" for s in states), 30.0), (
                procs.log("uav1")[-3000:]
            )
            assert wait_for(lambda: any(s.mode == "landed" for s in states), 20.0)
            assert agent.poll() is None  # it keeps running …
            count = len(states)
            time.sleep(1.0)
            assert len(states) > count + 5  # … and publishing its state
            assert wait_for(lambda: "uav1" in telemetry and telemetry["uav1"].faults > 0, 5.0)
            assert any("fault: ValueError" in w for w in telemetry["uav1"].warnings)
            procs.stop("uav1")
        finally:
            probe.close()
    log = procs.log("uav1")
    assert "Traceback" in log and "injected" in log and "holding the vehicle" in log
    modes = [s.mode for s in states]
    assert modes.index("landing") > modes.index("active")  # flew, then the failsafe
    last = states[-1]
    assert not last.airborne


def test_the_monitor_does_not_freeze_on_a_stopped_agent(tmp_path: Path) -> None:
    """Issue 9 item 8: an agent stopped with SIGSTOP is not current for the monitor: it takes
    part in no consensus error (a frozen η would give one of several metres) or collision."""
    name = f"frozen{free_port()}"
    config_path = swarm_config(tmp_path, name)
    out = tmp_path / "monitor"
    script = tmp_path / "script.toml"
    script.write_text(
        '[[step]]\nat_s = 0.0\ncommand = "activate"\n'
        "[[step]]\nat_s = 0.5\nrate = { t_y = 1.5 }\n",
        encoding="utf-8",
    )
    ids = ("uav1", "uav2", "uav3", "uav4")
    with router(tmp_path) as (procs, endpoint, net):
        probe, states, telemetry = listener(name, endpoint)
        try:
            procs.start(
                "monitor",
                swarmform(
                    "monitor", "--config", str(config_path), "--out", str(out), "--no-plots", *net
                ),
            )
            procs.start_agents(config_path, ids, *net)
            assert wait_for(lambda: set(ids) <= set(telemetry), 30.0), "agents did not come up"
            procs.start("operator", operator_argv(config_path, script, 60, *net))

            def newest_t_y(agent_id: str) -> float:
                mine = next((m for m in reversed(states) if m.sender_id == agent_id), None)
                return -1e9 if mine is None else mine.eta[4]

            assert wait_for(lambda: newest_t_y("uav1") > 9.0, 30.0), "the swarm did not move"
            procs.procs["uav4"].send_signal(signal.SIGSTOP)
            time.sleep(0.3)
            frozen_t_y = newest_t_y("uav4")
            # The others fly on 6 m while uav4's last state stays put.
            assert wait_for(lambda: newest_t_y("uav1") > frozen_t_y + 6.0, 30.0)
            procs.stop("operator", "uav1", "uav2", "uav3", "monitor")
            procs.procs["uav4"].send_signal(signal.SIGKILL)
        finally:
            probe.close()
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["stale_agent_frames"] > 20, metrics
    # What a monitor frozen on uav4's last state would have reported at the end: its η
    # against the survivors' (they flew on, and spread around the obstacle uav4 became).
    last = {s.sender_id: s for s in states}
    frozen_error = max(
        float(np.hypot.reduce(np.subtract(last["uav4"].eta, last[a].eta)))
        for a in ("uav1", "uav2", "uav3")
    )
    survivors_error = max(
        float(np.hypot.reduce(np.subtract(last[a].eta, last[b].eta)))
        for a, b in (("uav1", "uav2"), ("uav1", "uav3"), ("uav2", "uav3"))
    )
    assert frozen_error > 5.0
    assert metrics["final_consensus_error"] == pytest.approx(survivors_error, abs=0.3)
    assert metrics["max_consensus_error"] < 0.5 * frozen_error, metrics
    assert metrics["collisions"] == 0
    data = read_trace_csv(out / "trace.csv").arrays()
    times_s = data["times_s"]
    frozen = np.isnan(data["etas"][:, 3, 0])
    assert frozen.any() and not np.isnan(data["etas"][:, :3, 0]).any()
    # uav4 leaves the frames about stale_after_s after it stopped, for good.
    first_s = float(times_s[np.argmax(frozen)])
    assert frozen[np.argmax(frozen) :].all()
    assert (times_s[-1] - first_s) > 3.0
    assert load_config(config_path).runtime.stale_after_s == 1.0
