"""`swarmform sim` and `swarmform launch` fly the same agent: the same mode sequence.

One scenario with a take-off (the sim vehicles start on the ground), a shape change and an
operator failsafe (the operator → agent links are cut by a netem schedule for longer than
`operator_lost_after_s`, then healed), then a landing. In process the nodes run on a manual
clock over the in-memory bus; launched, four agent processes run over a real Zenoh router on
127.0.0.1 and a probe records their states. Compared: each agent's sequence of modes (not
their timing), and that both took off, switched to the line and landed.

Times in the netem schedule count from the launcher's start, the script's from the operator's
(which starts once every agent is alive, a few seconds later): the margins below keep the
order of events the same for any start-up delay under ~12 s.
"""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from swarmform.config import load_config
from swarmform.config.network import NetworkConfig
from swarmform.experiment.exchange import EmulatedExchange
from swarmform.netem import network_emulator_from_arg
from swarmform.sim import run_scenario
from swarmform.transport.bus import Bus
from swarmform.transport.messages import AgentState
from tests.builders import script_toml
from tests.conftest import free_port
from tests.integration.swarm_helpers import ROOT, swarmform, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

AGENTS = ("uav1", "uav2", "uav3", "uav4")
EXPECTED = ["idle", "active", "failsafe_hold", "active", "landing", "landed"]
SCRIPT = script_toml(
    (0.0, 'command = "takeoff"'),
    (1.0, 'command = "activate"'),
    (1.5, "rate = { t_y = 0.5 }"),
    (4.0, 'command = "shape"\nshape = "line"'),
    (10.0, "rate = { t_y = 0.0 }"),
    (26.0, 'command = "land"'),
    table="scenario.step",
)
OPERATOR_CUT = """
description = "the operator's links are cut from 18 s to 24 s"
default = ""
[[schedule]]
at_s = 18.0
[[schedule.link]]
src = "operator"
dst = "*"
spec = "loss 100%"
[[schedule]]
at_s = 24.0
"""


def write_scenario(tmp_path: Path, swarm: str) -> tuple[Path, Path]:
    agents = "".join(
        f'[[swarm.agents]]\nid = "{a}"\nvehicle = "sim://?start=ground"\n' for a in AGENTS
    )
    config = tmp_path / "parity.toml"
    config.write_text(
        f'[swarm]\nname = "{swarm}"\nshape = "grid"\ninitial_eta = [0.0, 6.0, 6.0, 0.0, 0.0]\n'
        f"{agents}"
        "[controller]\nrate_hz = 10.0\n"
        "[operator]\nhold_after_s = 0.5\noperator_lost_after_s = 2.0\n"
        'failsafe = "hold"\nshape_lead_s = 1.0\n'
        "[scenario]\nduration_s = 30.0\n"
        f"{SCRIPT}"
        "[sim]\nseed = 1\n",
        encoding="utf-8",
    )
    profile = tmp_path / "operator_cut.toml"
    profile.write_text(OPERATOR_CUT, encoding="utf-8")
    load_config(config)  # fail here, not in four subprocesses
    return config, profile


def modes_in_order(states: list[AgentState]) -> list[str]:
    modes: list[str] = []
    for state in sorted(states, key=lambda s: s.seq):
        if not modes or modes[-1] != state.mode:
            modes.append(state.mode)
    return modes


def collinear(points_m: np.ndarray) -> bool:
    """The references lie on one line (the "line" shape), whatever its scale or heading."""
    centred = points_m - points_m.mean(axis=0)
    smallest, largest = np.linalg.eigvalsh(centred.T @ centred)
    return bool(smallest < 1e-6 * largest)


def test_sim_and_launch_fly_the_same_mode_sequence(tmp_path: Path) -> None:
    port = free_port()
    config_path, profile_path = write_scenario(tmp_path, f"parity{port}")
    config = load_config(config_path)

    # In process: the same netem profile, read as an agent reads `--netem`, on the memory bus.
    emulator = network_emulator_from_arg(str(profile_path), config.sim.seed)
    simulated = run_scenario(
        config, exchange=EmulatedExchange(config.swarm.agent_ids, emulator), plots=False
    )
    sim_modes = {a: [c.mode.value for c in simulated.modes if c.agent_id == a] for a in AGENTS}
    refs = simulated.trace.arrays()["reference_m"]
    sim_line = collinear(refs[int(20.0 / config.controller.dt_s)])

    # Launched: router, monitor, four agent processes and the headless operator.
    states: list[AgentState] = []
    lock = threading.Lock()

    def on_state(msg: AgentState) -> None:
        with lock:
            states.append(msg)

    launcher = subprocess.Popen(
        swarmform(
            "launch",
            str(config_path),
            "--netem",
            str(profile_path),
            "--router-port",
            str(port),
            "--insecure",  # the probe below is a plain client
            "--out",
            str(tmp_path / "run"),
            "--quiet",
            "--no-plots",
        ),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    probe: Bus | None = None
    try:
        assert wait_for(lambda: launcher.poll() is not None or _port_open(port), 20.0)
        probe = Bus(
            NetworkConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"]),
            swarm=config.swarm.name,
            node_id="parityprobe",
        )
        probe.subscribe_states(on_state)
        _, stderr = launcher.communicate(timeout=150)
    finally:
        if probe is not None:
            probe.close()
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr[-3000:]
    with lock:
        by_agent = {a: [s for s in states if s.sender_id == a] for a in AGENTS}
    launch_modes = {a: modes_in_order(by_agent[a]) for a in AGENTS}
    last_active = [
        max((s for s in by_agent[a] if s.mode == "active"), key=lambda s: s.seq) for a in AGENTS
    ]
    launch_line = collinear(np.array([s.reference_m for s in last_active]))

    assert sim_modes == {a: EXPECTED for a in AGENTS}, sim_modes
    assert launch_modes == sim_modes
    # Taken off from the ground, flown as a line, landed: in both.
    assert sim_line and launch_line
    first_states = [min(by_agent[a], key=lambda s: s.seq) for a in AGENTS]
    last_states = [max(by_agent[a], key=lambda s: s.seq) for a in AGENTS]
    assert not any(s.airborne for s in first_states)
    assert all(any(s.airborne for s in by_agent[a]) for a in AGENTS)
    assert not any(s.airborne for s in last_states)


def _port_open(port: int) -> bool:
    import socket

    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0
