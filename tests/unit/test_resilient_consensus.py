"""Issue 9 item 3, in process: a member (uav2) publishing arbitrary η on its own key.

Six honest agent nodes and a hostile publisher that holds uav2's bus share one memory network
(every message through the real codec, over emulated links with 10 % loss and 50 ± 20 ms of
delay and unsynchronised tick phases, so receivers see the attacker's stream at different
times, as processes would); the real uav2 is not started. The honest ones fly
W-MSR with F = 1 (7 ≥ 3F + 1) and must stay together (consensus error ≤ 0.1) and apart (no
pair inside r_i + r_j + ε), for each of the issue's attacks. The same attack on the linear
consensus shows what W-MSR prevents, so the tests can fail.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from swarmform.config import SwarmformConfig, load_config_text
from swarmform.experiment.exchange import EmulatedExchange, phases_for
from swarmform.io.metrics import consensus_errors
from swarmform.netem import NetworkEmulator, profile_from_mapping
from swarmform.runtime.clock import ManualClock
from swarmform.sim.harness import SimSwarm
from swarmform.transport.memory import MemoryBus
from swarmform.transport.messages import AgentState
from tests.builders import agent_state

IDS = tuple(f"uav{k}" for k in range(1, 8))
HOSTILE = "uav2"
DT_S = 0.1


def config(consensus: str = "wmsr") -> SwarmformConfig:
    agents = "".join(f'[[swarm.agents]]\nid = "{i}"\n' for i in IDS)
    return load_config_text(
        f'[swarm]\nname = "res"\nshape = "circle"\nspacing_m = 1.0\n'
        f"initial_eta = [0.0, 10.0, 10.0, 0.0, 0.0]\n{agents}"
        f'[controller]\nconsensus = "{consensus}"\nwmsr_f = 1\nconsensus_gain = 4.0\n'
        "[sim]\nestimate_noise = false\n"
        "[scenario]\nduration_s = 12.0\n"
        '[[scenario.step]]\nat_s = 0.0\ncommand = "activate"\n'
        "[[scenario.step]]\nat_s = 0.5\nrate = { t_y = 0.5, phi = 0.05 }\n"
    )


Attack = Callable[[int, float, AgentState | None], list[tuple[int, tuple[float, ...]]]]
"""(tick, time, newest honest state heard) -> [(seq, η)] to publish as uav2 this tick."""


def large_seq_scale_3(
    k: int, t_s: float, seen: AgentState | None
) -> list[tuple[int, tuple[float, ...]]]:
    eta = (0.0, 3.0, 3.0, 0.0, 0.0) if seen is None else (seen.eta[0], 3.0, 3.0, *seen.eta[3:])
    return [(10**12 + k, eta)]


def translated_copy(
    k: int, t_s: float, seen: AgentState | None
) -> list[tuple[int, tuple[float, ...]]]:
    if seen is None:
        return []
    phi, sx, sy, tx, ty = seen.eta
    return [(k + 1, (phi, sx, sy, tx + 30.0, ty))]


def coordinated(k: int, t_s: float, seen: AgentState | None) -> list[tuple[int, tuple[float, ...]]]:
    """Two targets interleaved faster than the agents tick, each drifting at the edge of what
    the jump check lets through: one pulls the scale down and left, one up and right."""
    if seen is None:
        return []
    phi, sx, sy, tx, ty = seen.eta
    drift = min(0.15 * t_s, 4.0)
    low = (phi - 0.3, sx - drift, sy - drift, tx - 2 * drift, ty)
    high = (phi + 0.3, sx + drift, sy + drift, tx + 2 * drift, ty)
    return [(4 * k + 1, low), (4 * k + 2, high), (4 * k + 3, low), (4 * k + 4, high)]


def fly(cfg: SwarmformConfig, attack: Attack) -> dict[str, float]:
    clock = ManualClock()
    profile = profile_from_mapping({"default": "loss random 10% delay 50ms 20ms"}, "links")
    exchange = EmulatedExchange(
        IDS, NetworkEmulator(profile, 1), phases_for(IDS, cfg.controller.dt_s, 1)
    )
    swarm = SimSwarm(cfg, clock, seed=1, exchange=exchange)
    index = IDS.index(HOSTILE)
    swarm.nodes[index].close()  # the real uav2 is not running …
    honest = [n for n in swarm.nodes if n.agent_id != HOSTILE]
    vehicles = [v for i, v in enumerate(swarm.vehicles) if i != index]
    hostile: MemoryBus = swarm.network.bus(  # … its key is the attacker's
        HOSTILE, link_emulation=exchange.link, link_phase_s=exchange.phase_s(HOSTILE)
    )
    hostile.declare_liveliness(HOSTILE)
    heard: list[AgentState] = []
    hostile.subscribe_states(heard.append)
    swarm.nodes = honest
    radii = np.array([cfg.swarm.agent(n.agent_id).radius_m for n in honest])
    eps_m = cfg.controller.clearance_m
    ia, ib = np.triu_indices(len(honest), k=1)
    worst_clearance_m = np.inf
    errors: list[float] = []
    start_t_y = honest[0].planner.eta[4]
    for k in range(round(cfg.scenario.duration_s / DT_S) + 1 if cfg.scenario else 0):
        t_s = k * DT_S
        hostile.pump(t_s)
        seen = heard[-1] if heard else None
        slot = swarm.config.start_positions_m()[index]
        for seq, eta in attack(k, t_s, seen):
            hostile.publish(
                agent_state(
                    HOSTILE,
                    seq,
                    sent_time_s=t_s,
                    eta=tuple(float(v) for v in eta),
                    position_m=(float(slot[0]), float(slot[1])),
                )
            )
        swarm.tick(t_s)
        errors.append(float(consensus_errors(np.array([[n.planner.eta for n in honest]]))[0]))
        true_m = np.array([v.ground_truth_m() for v in vehicles])
        distance_m = np.hypot(*(true_m[ia] - true_m[ib]).T)
        worst_clearance_m = min(
            worst_clearance_m, float(np.min(distance_m - radii[ia] - radii[ib] - eps_m))
        )
    rejected: dict[str, int] = {}
    for node in honest:
        for reason, count in node.planner.rejected.items():
            rejected[reason] = rejected.get(reason, 0) + count
    return {
        "max_consensus_error": max(errors),
        "min_clearance_m": worst_clearance_m,
        "travelled_m": float(np.mean([n.planner.eta[4] for n in honest]) - start_t_y),
        "min_scale": float(min(min(n.planner.eta[1:3]) for n in honest)),
        "eta_jump": float(rejected.get("eta_jump", 0)),
    }


@pytest.mark.parametrize("attack", [large_seq_scale_3, translated_copy, coordinated])
def test_wmsr_keeps_the_honest_members_together_and_apart(attack: Attack) -> None:
    out = fly(config("wmsr"), attack)
    assert out["max_consensus_error"] <= 0.1, out
    assert out["min_clearance_m"] > 0.0, out
    assert out["travelled_m"] == pytest.approx(0.5 * 11.5, abs=1.0)  # still flying the command
    assert out["min_scale"] > 9.5, out  # not dragged to the floor


def test_the_coordinated_attack_is_mostly_refused_as_jumps() -> None:
    out = fly(config("wmsr"), coordinated)
    assert out["eta_jump"] > 500  # 6 receivers × 4 states a tick: most of them are jumps


@pytest.mark.parametrize("attack", [large_seq_scale_3, translated_copy])
def test_the_linear_consensus_is_dragged_by_the_same_attack(attack: Attack) -> None:
    """Dragged apart or down, or (the separation guard and the hold catching what the
    consensus let in) stopped short of the commanded flight: the mission is lost either way."""
    out = fly(config("linear"), attack)
    dragged = out["max_consensus_error"] > 0.1 or out["min_scale"] < 9.5
    stalled = out["travelled_m"] < 0.5 * 11.5 - 1.0
    assert dragged or stalled, out
