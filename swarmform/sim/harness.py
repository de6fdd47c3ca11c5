"""In-process simulator: N agents, each with its own η copy, on a manual clock.

Each agent runs the same `FormationAgent` logic as the agent process; states travel
through a `StateExchange` (direct delivery here; the experiment runner plugs in one that
goes through the link emulator). Vehicles are `SimVehicle`s. One tick, at time t:

1. every vehicle advances to t and reports its estimate;
2. states published at earlier ticks that are due are handed to their receivers;
3. every agent runs its control step and sends its reference to its vehicle;
4. every agent publishes its state; the trace records the frame.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from swarmform import core
from swarmform.config import SwarmformConfig, load_config
from swarmform.console.commands import ShapeCycle
from swarmform.console.script import ScriptPlayer, steps_from_config
from swarmform.io.metrics import compute_metrics
from swarmform.io.trace import Trace
from swarmform.runtime.clock import ManualClock
from swarmform.runtime.formation_agent import FormationAgent
from swarmform.vehicles.sim import SimVehicle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StateSample:
    """What one agent broadcasts each tick (the in-process twin of `AgentState`)."""

    sender_id: str
    seq: int
    sent_time_s: float
    eta: FloatArray
    position_m: FloatArray
    covariance_m2: FloatArray
    healthy: bool
    eta_rate: FloatArray = field(default_factory=lambda: np.zeros(5))


class StateExchange(Protocol):
    def send(self, sample: StateSample, now_s: float) -> None: ...

    def receive(self, receiver_id: str, now_s: float) -> list[StateSample]: ...

    def stats(self) -> dict[str, Any]: ...


class DirectExchange:
    """Every state reaches every other agent at the next tick, unchanged."""

    def __init__(self, agent_ids: tuple[str, ...]) -> None:
        self._ids = agent_ids
        self._inbox: dict[str, list[StateSample]] = {i: [] for i in agent_ids}
        self._sent = 0

    def send(self, sample: StateSample, now_s: float) -> None:
        self._sent += 1
        for receiver in self._ids:
            if receiver != sample.sender_id:
                self._inbox[receiver].append(sample)

    def receive(self, receiver_id: str, now_s: float) -> list[StateSample]:
        samples, self._inbox[receiver_id] = self._inbox[receiver_id], []
        return samples

    def stats(self) -> dict[str, Any]:
        sent = self._sent * (len(self._ids) - 1)
        return {"messages_sent": sent, "messages_delivered": sent, "messages_dropped": 0}


@dataclass(frozen=True)
class SimResult:
    metrics: dict[str, Any]
    trace: Trace
    outputs: list[Path]


def covariance_schedule(config: SwarmformConfig, agent_index: int) -> Callable[[float], FloatArray]:
    agent = config.swarm.agents[agent_index]
    return lambda t_s: np.asarray(agent.covariance_at(t_s), dtype=np.float64)


def run_scenario(
    config: SwarmformConfig,
    out_dir: Path | None = None,
    exchange: StateExchange | None = None,
    plots: bool = True,
    seed: int | None = None,
) -> SimResult:
    """Fly the scenario of `config` to its end; write outputs into `out_dir` when given."""
    wall_start_s = time.perf_counter()
    ids = config.swarm.agent_ids
    n = len(ids)
    seed = config.sim.seed if seed is None else seed
    clock = ManualClock()
    exchange = exchange if exchange is not None else DirectExchange(ids)
    agents = [FormationAgent(config, agent_id) for agent_id in ids]
    start_m = core.vrb_positions(agents[0].eta, agents[0].formation.base_m)
    vehicles = [
        SimVehicle(
            initial_position_m=start_m[i],
            altitude_m=config.swarm.altitude_m,
            covariance_at=covariance_schedule(config, i),
            seed=seed * 1000 + i,
            speed_max_m_s=config.sim.vehicle_speed_max_m_s,
            tracking_time_constant_s=config.sim.tracking_time_constant_s,
            estimate_noise=config.sim.estimate_noise,
        )
        for i in range(n)
    ]
    scenario = config.scenario
    player = ScriptPlayer(steps_from_config(scenario.step if scenario is not None else ()), 0.0)
    shapes = ShapeCycle(
        config.operator.shapes,
        config.swarm.shape
        if config.swarm.shape in config.operator.shapes
        else config.operator.shapes[0],
    )
    active = config.runtime.autostart
    duration_s = scenario.duration_s if scenario is not None else 60.0
    dt_s = config.controller.dt_s
    steps = round(duration_s / dt_s)
    trace = Trace(ids)
    infeasible_ticks = 0
    for k in range(steps + 1):
        t_s = k * dt_s
        clock.sleep_until(t_s)
        for command in player.advance(t_s):
            name = command.command
            if name in ("activate", "resume", "takeoff"):
                active = True
            elif name in ("hold", "land", "estop"):
                active = False
            elif name in ("shape", "next_shape", "previous_shape"):
                if name == "shape" and command.shape is not None:
                    shape = shapes.set(command.shape)
                else:
                    shape = shapes.step(1 if name == "next_shape" else -1)
                base = core.make_shape(shape, n, config.swarm.spacing_m)  # type: ignore[arg-type]
                for agent in agents:
                    agent.set_shape(base)
        estimates = []
        for vehicle in vehicles:
            vehicle.poll(t_s)
            estimates.append(vehicle.estimate())
        for agent in agents:
            for sample in exchange.receive(agent.agent_id, t_s):
                agent.on_neighbour_state(
                    sample.sender_id,
                    sample.eta,
                    sample.covariance_m2,
                    sample.position_m,
                    sample.healthy,
                    sample.seq,
                    t_s,
                    sent_at_s=sample.sent_time_s,
                    eta_rate=sample.eta_rate,
                )
        rate = player.rate if active and player.deadman else np.zeros(5)
        outputs = []
        for agent, vehicle, estimate in zip(agents, vehicles, estimates, strict=True):
            out = agent.tick(t_s, estimate.covariance_m2, rate, active)
            vehicle.send_reference(out.reference_m, config.swarm.altitude_m)
            outputs.append(out)
        seq = k + 1
        for agent, estimate, out in zip(agents, estimates, outputs, strict=True):
            exchange.send(
                StateSample(
                    agent.agent_id,
                    seq,
                    t_s,
                    agent.eta.copy(),
                    estimate.position_m,
                    estimate.covariance_m2,
                    estimate.healthy,
                    out.result.feedforward_rate if out.result is not None else np.zeros(5),
                ),
                t_s,
            )
        acted = np.array(
            [o.result is not None and o.result.diagnostics.projection_acted for o in outputs]
        )
        infeasible = np.array(
            [o.result is not None and o.result.diagnostics.infeasible for o in outputs]
        )
        infeasible_ticks += int(infeasible.any())
        trace.append(
            t_s,
            np.array([o.eta for o in outputs]),
            np.array([v.true_position_m() for v in vehicles]),
            np.array([e.position_m for e in estimates]),
            np.array([o.reference_m for o in outputs]),
            np.array([e.covariance_m2 for e in estimates]),
            acted,
            infeasible,
        )
        if scenario is not None and scenario.end_when_passed and _goal_reached(config, vehicles):
            break
    wall_time_s = time.perf_counter() - wall_start_s
    metrics = compute_metrics(
        trace,
        config,
        wall_time_s=wall_time_s,
        extra={"mode": "inproc", "seed": seed, **exchange.stats()},
    )
    written: list[Path] = []
    if out_dir is not None:
        written = write_outputs(trace, config, metrics, out_dir, plots=plots)
    return SimResult(metrics, trace, written)


def _goal_reached(config: SwarmformConfig, vehicles: list[SimVehicle]) -> bool:
    assert config.scenario is not None
    goal = config.scenario.goal
    positions = np.array([v.true_position_m() for v in vehicles])
    ok = True
    if goal.beyond_y_m is not None:
        ok &= bool((positions[:, 1] > goal.beyond_y_m).all())
    if goal.beyond_x_m is not None:
        ok &= bool((positions[:, 0] > goal.beyond_x_m).all())
    return ok and (goal.beyond_x_m is not None or goal.beyond_y_m is not None)


def write_outputs(
    trace: Trace,
    config: SwarmformConfig,
    metrics: dict[str, Any],
    out_dir: Path,
    plots: bool = True,
) -> list[Path]:
    """metrics.json, trace.csv and (optionally) the PNG figures, into `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics_path = out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    trace_path = out_dir / "trace.csv"
    trace.write_csv(trace_path)
    written = [metrics_path, trace_path]
    if plots:
        from swarmform.io.plots import write_plots

        written += write_plots(trace, config, out_dir)
    return written


def run_scenario_file(path: str | Path, out_dir: Path | None = None) -> dict[str, Any]:
    """Load a scenario TOML and run it; the metrics dict (used by the benchmarks)."""
    return run_scenario(load_config(path), out_dir=out_dir, plots=out_dir is not None).metrics
