"""Safety that holds whatever arrives (issue 9), in the in-process simulator: safe shape
morphs, hold when the constraints cannot be met between obstacles, and the separation guard
against a hostile member."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarmform.config import SwarmformConfig, load_config, load_config_text
from swarmform.console.commands import SlotPlanner
from swarmform.io.metrics import consensus_errors
from swarmform.runtime.clock import ManualClock
from swarmform.runtime.node import AgentNode
from swarmform.sim import run_scenario
from swarmform.transport.memory import MemoryNetwork
from swarmform.transport.messages import ModeCommand
from swarmform.vehicles import open_agent_vehicle
from tests.builders import agent_state

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "configs" / "scenarios"
DT_S = 0.1


def test_three_shape_switches_at_the_bound_keep_every_promise() -> None:
    """configs/scenarios/shapes6.toml: shrink to the bound, then circle -> triangle -> line ->
    grid. Before (instant switches): one contact, clearance -1.7 m."""
    m = run_scenario(load_config(SCENARIOS / "shapes6.toml"), plots=False).metrics
    assert m["collisions"] == 0
    assert m["min_ref_bound_margin_m"] >= -1e-6
    assert m["min_pair_clearance_m"] >= 0.0
    assert m["shape_refused"] == 0 and m["guard_acted"] == 0 and m["hold_ticks"] == 0
    assert m["min_scale"] < 2.2  # it did shrink to the circle's bound (s = 2.12) first


def _circle6(morph: bool) -> SwarmformConfig:
    agents = "".join(f'[[swarm.agents]]\nid = "uav{k}"\n' for k in range(1, 7))
    return load_config_text(
        '[swarm]\nname = "c6"\nshape = "circle"\nspacing_m = 2.0\n'
        "initial_eta = [0.0, 2.5, 2.5, 0.0, 0.0]\n" + agents + "[controller]\n"
        "consensus_gain = 2.0\n[runtime]\nautostart = true\n[sim]\nestimate_noise = false\n"
        "[scenario]\nduration_s = 20.0\n"
        + (
            '[[scenario.step]]\nat_s = 1.0\ncommand = "shape"\nshape = "triangle"\n'
            if morph
            else ""
        )
    )


def test_issue_reproduction_circle_to_triangle() -> None:
    """Issue 9 item 1: 6 drones in a circle at s = 2.5, switch to triangle. An instant switch
    (the old behaviour, `set_shape`) plans pairs far inside the bound; the morph keeps it."""
    cfg = _circle6(morph=True)
    result = run_scenario(cfg, plots=False)
    m = result.metrics
    assert m["collisions"] == 0 and m["min_ref_bound_margin_m"] >= -1e-6
    assert m["min_pair_clearance_m"] >= 0.0
    # the old instant switch, for contrast: every slot jumps metres at once, and the
    # straight lines the vehicles then fly (slot order, no assignment) bring a pair within
    # 3.1 m (bound 4.2 m); under the assignment the closest is 4.8 m
    from swarmform.core import make_shape, vrb_positions
    from swarmform.core.morph import assign_slots, assigned, path_minima

    base = cfg.base_configuration()
    eta = np.array(cfg.swarm.initial_eta)
    goal = make_shape("triangle", 6, 2.0)
    jumps = np.hypot(*(vrb_positions(eta, goal) - vrb_positions(eta, base)).T)
    assert jumps.max() > 1.0

    def closest(end: np.ndarray) -> float:
        f, s = np.triu_indices(6, 1)
        a, e = (base[s] - base[f]) * 2.5, (end[s] - end[f]) * 2.5
        return float(path_minima(a[:, 0], a[:, 1], e[:, 0], e[:, 1], 0.0)[1].min())

    assert closest(goal) < 4.2 < closest(assigned(goal, assign_slots(base, goal)))


def test_degraded_estimate_between_obstacles_holds_instead_of_thrashing() -> None:
    """Issue 9 item 7 (configs/scenarios/corridor_degraded.toml): uav4's sigma rises from 0.1 m
    to 2.5 m for 6 s in the corridor. Before: clearance -0.36 m, planned margins -6.3 m,
    copies 2.9 apart. Now: every agent holds, no pair enters eps, the copies stay together,
    and the formation resumes and passes."""
    result = run_scenario(load_config(SCENARIOS / "corridor_degraded.toml"), plots=False)
    m = result.metrics
    assert m["collisions"] == 0 and m["obstacle_collisions"] == 0
    assert m["min_pair_clearance_m"] >= 0.0
    assert m["max_consensus_error"] <= 0.2
    assert m["passed"]
    assert m["hold_ticks"] > 0
    data = result.trace.arrays()
    held = data["infeasible"].any(axis=1)
    times = data["times_s"][held]
    assert times.min() >= 27.0 and times.max() <= 34.0  # while the estimate is degraded
    assert consensus_errors(data["etas"])[held].max() <= 0.2
    # Leaving a hold, the slot of eta (moved by consensus while the reference held) is not
    # where the reference is: the reference still moves at most v_max dt per tick (it jumped
    # 2.8 m before the guard's reach rule).
    config = load_config(SCENARIOS / "corridor_degraded.toml")
    steps_m = np.hypot(*np.moveaxis(np.diff(data["reference_m"], axis=0), -1, 0))
    assert steps_m.max() <= config.controller.v_max_m_s * config.controller.dt_s * (1 + 1e-9)


# ------------------------------------------------------------------ a hostile member
class _Link:
    """An emulated link that delivers at once, or never (the hostile member is out of range
    of some agents, so the honest copies of eta are pulled differently)."""

    def __init__(self, deliver: bool) -> None:
        self.deliver = deliver
        self.queue: list[bytes] = []

    def offer(self, payload: bytes, now_s: float) -> None:
        if self.deliver:
            self.queue.append(payload)

    def pop_due(self, now_s: float) -> list[bytes]:
        out, self.queue = self.queue, []
        return out


HOSTILE = "uav5"
PULLED = ("uav1", "uav2")


def _hostile_swarm(guard: bool, ticks: int = 200) -> tuple[float, float, int]:
    """Four honest nodes and a hostile member on uav5's key publishing a copy of eta
    translated 30 m along +x (heard by uav1 and uav2 only). Returns the smallest honest
    reference distance and true distance minus r_i + r_j + eps, and the guard's count."""
    agents = "".join(f'[[swarm.agents]]\nid = "uav{k}"\n' for k in range(1, 6))
    cfg = load_config_text(
        '[swarm]\nname = "hostile"\nshape = "grid"\ninitial_eta = [0.0, 6.0, 6.0, 0.0, 0.0]\n'
        + agents
        + "[controller]\nconsensus_gain = 2.0\n[runtime]\nautostart = true\n"
        "[sim]\nestimate_noise = false\n"
    )
    clock = ManualClock()
    network = MemoryNetwork("hostile", clock)
    nodes = []
    for agent_id in cfg.swarm.agent_ids[:4]:
        bus = network.bus(
            agent_id,
            link_emulation=lambda src, dst: _Link(src != HOSTILE or dst in PULLED),
        )
        vehicle = open_agent_vehicle(cfg, agent_id, clock, seed=1)
        node = AgentNode(cfg, agent_id, bus, vehicle, clock)
        node.planner.safety.guard_enabled = guard
        nodes.append(node)
        node.start()
    hostile = network.bus(HOSTILE)
    eps = cfg.controller.clearance_m
    worst_ref, worst_true = np.inf, np.inf
    for k in range(ticks):
        t = k * DT_S
        clock.sleep_until(t)
        eta = nodes[0].planner.eta
        hostile.publish(
            agent_state(
                HOSTILE,
                k + 1,
                sent_time_s=t,
                tick_time_s=t,
                eta=(float(eta[0]), float(eta[1]), float(eta[2]), float(eta[3]) + 30.0,
                     float(eta[4])),
                position_m=(500.0, 500.0),
                reference_m=(500.0, 500.0),
            )
        )
        network.flush()
        for node in nodes:
            node.tick(t)
        refs = np.array([n.last.output.reference_m for n in nodes if n.last is not None])
        true = np.array([n.vehicle.ground_truth_m() for n in nodes])
        for a in range(4):
            for b in range(a + 1, 4):
                worst_ref = min(worst_ref, float(np.hypot(*(refs[a] - refs[b]))) - (0.8 + eps))
                worst_true = min(worst_true, float(np.hypot(*(true[a] - true[b]))) - (0.8 + eps))
    return worst_ref, worst_true, sum(n.planner.safety.counters.guard_acted for n in nodes)


def test_hostile_member_pulls_references_into_eps_without_the_guard() -> None:
    worst_ref, worst_true, acted = _hostile_swarm(guard=False)
    assert acted == 0
    assert worst_ref < -0.5 and worst_true < 0.0  # the attack works on the method alone


def test_the_guard_keeps_every_pair_out_of_eps_against_a_hostile_member() -> None:
    worst_ref, worst_true, acted = _hostile_swarm(guard=True)
    assert acted > 0
    assert worst_ref >= -1e-6
    assert worst_true >= 0.0


@pytest.mark.parametrize("name", ["corridor.toml", "three_cylinders.toml"])
def test_clean_scenarios_never_trigger_the_guard_or_a_hold(name: str) -> None:
    m = run_scenario(load_config(SCENARIOS / name), plots=False).metrics
    assert m["guard_acted"] == 0 and m["hold_ticks"] == 0 and m["passed"]


def test_slot_planner_commits_the_assignment_it_sends() -> None:
    cfg = load_config(SCENARIOS / "shapes6.toml")
    planner = SlotPlanner.from_config(cfg)
    first = planner.assignment("triangle")
    planner.commit("triangle", first)
    again = planner.assignment("triangle")
    assert again == first  # already in those slots: nobody moves
    msg = ModeCommand(sender_id="o", seq=1, sent_time_s=0.0, command="shape", shape="line",
                      assignment=planner.assignment("line"))
    assert msg.assignment is not None and sorted(msg.assignment) == list(range(6))
