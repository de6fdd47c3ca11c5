"""The multi-process runtime: real agent processes, a real router, real Zenoh on 127.0.0.1."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarmform.config import load_config
from swarmform.io.metrics import consensus_errors
from swarmform.io.trace import read_trace_csv
from swarmform.sim import run_scenario
from swarmform.transport import keys
from swarmform.transport.bus import Bus
from swarmform.transport.codec import encode
from tests.builders import agent_state
from tests.conftest import free_port
from tests.integration.swarm_helpers import (
    ROOT,
    launch,
    launch_argv,
    listener,
    metrics,
    operator_argv,
    port_open,
    processes_mentioning,
    router,
    swarm_config,
    swarmform,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_four_agent_processes_fly_the_corridor_like_the_simulator(tmp_path: Path) -> None:
    config_path = swarm_config(tmp_path, f"corr{free_port()}")
    out = tmp_path / "run"
    result = launch(config_path, out)
    assert result.returncode == 0, result.stderr[-3000:]
    live = metrics(out)
    simulated = run_scenario(load_config(config_path), plots=False).metrics
    assert live["collisions"] == 0
    assert live["passed"] and simulated["passed"]
    assert live["final_consensus_error"] < 0.05
    # The same qualitative result: the formation shrinks to the same constrained size.
    assert live["min_scale"] < 0.6 * live["initial_scale"][0]
    assert abs(live["min_scale"] - simulated["min_scale"]) < 0.3
    assert live["state_latency_p50_s"] is not None and live["state_latency_p50_s"] < 0.05
    assert processes_mentioning(str(out)) == []


def test_lossy_delayed_links_still_converge_without_collisions(tmp_path: Path) -> None:
    config_path = swarm_config(tmp_path, f"lossy{free_port()}")
    config = config_path.read_text(encoding="utf-8")
    # Open space: the links are under test, not the corridor (obstacle rows removed).
    config = config[: config.index("[[obstacle_rows]]")] + config[config.index("[scenario]") :]
    script_start = config.index("[[scenario.step]]")
    # Translate, shrink, then hold still: the copies of η must agree again once it stops.
    config_path.write_text(
        config[:script_start].replace("duration_s = 26.0", "duration_s = 16.0")
        + '[[scenario.step]]\nat_s = 0.0\ncommand = "activate"\n'
        + "[[scenario.step]]\nat_s = 0.5\nrate = { t_y = 1.0 }\n"
        + "[[scenario.step]]\nat_s = 5.0\nrate = { s_x = -1.0, t_x = 0.5 }\n"
        + "[[scenario.step]]\nat_s = 8.0\nrate = { phi = 0.0 }\n",
        encoding="utf-8",
    )
    out = tmp_path / "run"
    result = launch(config_path, out, "--netem", "loss 20% delay 100ms 20ms")
    assert result.returncode == 0, result.stderr[-3000:]
    live = metrics(out)
    assert live["collisions"] == 0
    assert live["max_consensus_error"] > 0.01  # the links really disturbed the copies …
    # … and they converged again while holding still (the median over the last 4 s: on two
    # shared cores another test's start-up can starve an agent for a moment, its neighbours
    # then see it stale and react, conservatively, for a tick or two).
    data = read_trace_csv(out / "trace.csv").arrays()
    hold = data["times_s"] > data["times_s"][-1] - 4.0
    assert float(np.median(consensus_errors(data["etas"][hold]))) < 0.02
    # The emulation really acted: about a fifth of the state messages were dropped.
    dropped, delivered = live["messages_dropped"], live["messages_delivered"]
    assert 0.1 < dropped / (dropped + delivered) < 0.3


def test_killed_agent_is_noticed_quickly_and_survivors_keep_clearance(tmp_path: Path) -> None:
    swarm = f"kill{free_port()}"
    config_path = swarm_config(tmp_path, swarm)
    # Shrink toward the constraints so they are active when the agent dies.
    script = tmp_path / "shrink.toml"
    script.write_text(
        '[[step]]\nat_s = 0.0\ncommand = "activate"\n'
        "[[step]]\nat_s = 0.5\nrate = { s_x = -1.0, s_y = -1.0 }\n",
        encoding="utf-8",
    )
    out = tmp_path / "run"
    probe: Bus | None = None
    with router(tmp_path, 15.0) as (procs, endpoint, net):
        try:
            procs.start(
                "monitor",
                swarmform(
                    "monitor", "--config", str(config_path), "--out", str(out), "--no-plots", *net
                ),
            )
            procs.start_agents(config_path, ("uav1", "uav2", "uav3", "uav4"), *net)
            probe, _, latest = listener(swarm, endpoint)
            assert wait_for(lambda: len(latest) == 4, 20.0), "agents did not come up"
            procs.start("operator", operator_argv(config_path, script, 30, *net))
            assert wait_for(lambda: all(t.constraint_active for t in latest.values()), 20.0), (
                "the formation never reached its constraints"
            )
            procs.procs["uav4"].send_signal(signal.SIGKILL)
            killed_at = time.monotonic()
            noticed = wait_for(
                lambda: all(
                    not latest[a].neighbours["uav4"].alive and latest[a].sent_time_s > killed_at
                    for a in ("uav1", "uav2", "uav3")
                ),
                5.0,
                interval_s=0.01,
            )
            # Telemetry comes at 2 Hz, so the probe sees a detection up to 0.5 s late.
            detection_s = time.monotonic() - killed_at
            assert noticed and detection_s < 1.5 + 0.5, detection_s
            time.sleep(4.0)  # survivors fly on with the dead agent as an obstacle
            procs.stop("operator", "uav1", "uav2", "uav3", "monitor")
        finally:
            if probe is not None:
                probe.close()
    trace = read_trace_csv(out / "trace.csv")
    data = trace.arrays()
    true_m = data["true_m"][:, :3, :]  # survivors only
    config = load_config(config_path)
    bound_m = 2 * 0.4 + config.controller.clearance_m
    for a in range(3):
        for b in range(a + 1, 3):
            distance_m = np.hypot(*(true_m[:, a, :] - true_m[:, b, :]).T)
            assert distance_m.min() > bound_m, (a, b, distance_m.min())


def test_hostile_publisher_is_counted_and_changes_nothing(tmp_path: Path) -> None:
    swarm = f"hostile{free_port()}"
    config_path = swarm_config(tmp_path, swarm)
    port = free_port()
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        launch_argv(
            config_path,
            out,
            "--router-port",
            str(port),
            "--insecure",  # the codec's own defences, with nothing in front of them
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    try:
        assert wait_for(lambda: port_open(port), 20.0)
        conf = zenoh.Config.from_json5(
            json.dumps(
                {
                    "mode": "client",
                    "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                    "scouting": {"multicast": {"enabled": False}},
                }
            )
        )
        session = zenoh.open(conf)
        good = agent_state("uav1", 10**9)
        valid = encode(good)
        wrong_version = valid.replace(b"\xa6schema\x01", b"\xa6schema\x07")
        payloads = [
            bytes(np.random.default_rng(0).integers(0, 256, 300, dtype=np.uint8)),  # random bytes
            encode(dataclasses.replace(good, sender_id="uav2")),  # uav2's state on uav1's key
            b"\x00" * (1 << 20),  # 1 MB
            wrong_version,
            encode(dataclasses.replace(good, eta=(math.nan, 10.0, 10.0, 0.0, 0.0))),
        ]
        assert valid not in payloads  # every one of them must be invalid
        # Hostile traffic during flight: first wait until every agent holds its liveliness
        # token (it subscribes before declaring it), however slowly the machine starts them.
        def every_agent_alive() -> bool:
            replies = session.liveliness().get(keys.all_alive_key(swarm), timeout=1.0)
            return len({str(r.ok.key_expr) for r in replies if r.ok is not None}) == 4

        assert wait_for(every_agent_alive, 60.0)
        key = keys.state_key(swarm, "uav1")
        for _ in range(20):
            for payload in payloads:
                session.put(key, payload)
            session.put(keys.rate_key(swarm), b"\xc1garbage")
            time.sleep(0.1)
        session.close()  # type: ignore[no-untyped-call]
        _, stderr = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr[-3000:]
    live = metrics(out)
    assert live["collisions"] == 0 and live["passed"]
    assert live["final_consensus_error"] < 0.05
    network = json.loads((out / "network.json").read_text())
    rejected: dict[str, int] = {}
    for agent in ("uav2", "uav3", "uav4"):
        for reason, count in network["agents"][agent]["rejected"].items():
            rejected[reason] = rejected.get(reason, 0) + count
    for reason in ("malformed", "sender_mismatch", "oversized", "wrong_schema", "non_finite"):
        assert rejected.get(reason, 0) > 0, rejected


def test_two_swarms_on_one_router_do_not_interfere(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        swarmform("router", "--listen", endpoint),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_for(lambda: port_open(port), 15.0)
        north = swarm_config(tmp_path, f"north{port}")
        east = swarm_config(
            tmp_path,
            f"east{port}",
            **{
                "rate = { t_y = 1.5 }": "rate = { t_x = 1.0 }",
                "beyond_y_m = 32.0": "beyond_x_m = 20.0",
            },
        )
        runs = [
            subprocess.Popen(
                launch_argv(
                    cfg,
                    tmp_path / cfg.stem,
                    "--router",
                    endpoint,
                    "--insecure",  # a plain router this launch did not start
                    "--duration",
                    "16",
                ),
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
            for cfg in (north, east)
        ]
        for run in runs:
            _, stderr = run.communicate(timeout=120)
            assert run.returncode == 0, stderr.decode()[-3000:]
    finally:
        router.send_signal(signal.SIGTERM)
        router.wait(15)
    m_north = metrics(tmp_path / north.stem)
    m_east = metrics(tmp_path / east.stem)
    # Same agent ids on the same router: interference would mix their η and break consensus.
    for m in (m_north, m_east):
        assert m["collisions"] == 0
        assert m["max_consensus_error"] < 1.0
    assert m_north["final_eta_mean"][4] > 20.0 and abs(m_north["final_eta_mean"][3]) < 1.0
    assert m_east["final_eta_mean"][3] > 10.0 and abs(m_east["final_eta_mean"][4] - 8.0) < 1.0


def test_sigint_stops_every_process_cleanly(tmp_path: Path) -> None:
    config_path = swarm_config(tmp_path, f"sigint{free_port()}")
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        launch_argv(config_path, out, "--duration", "120"),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert wait_for(lambda: len(processes_mentioning(str(config_path))) >= 6, 30.0)
        assert wait_for(lambda: (out / "logs" / "operator.log").exists(), 30.0)
        time.sleep(2.0)
        launcher.send_signal(signal.SIGINT)
        _, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr.decode()[-3000:]
    assert (out / "metrics.json").exists()
    assert wait_for(lambda: processes_mentioning(str(config_path)) == [], 5.0)
    for log in ("uav1", "uav2", "uav3", "uav4"):
        assert "stopped after" in (out / "logs" / f"{log}.log").read_text()


def test_demo_command_flies_and_says_where_the_figures_are(tmp_path: Path) -> None:
    config_path = swarm_config(tmp_path, f"demo{free_port()}")
    out = tmp_path / "demo"
    result = subprocess.run(
        swarmform("demo", "--scenario", str(config_path), "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=150,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"figures: {out / 'distances.png'}" in result.stdout
    assert (out / "trajectories.png").stat().st_size > 10_000
    assert metrics(out)["collisions"] == 0
