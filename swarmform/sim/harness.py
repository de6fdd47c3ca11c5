"""In-process simulator: N agent nodes and a scripted operator on one manual clock.

It flies the same `runtime.node.AgentNode` the agent process flies, so the mode machine,
failsafes, shape changes and take-off behave as in `swarmform launch`. The nodes talk over a
`transport.memory.MemoryNetwork` (every message through the real codec); the operator is the
console's own `OperatorSession` playing the scenario's `[[scenario.step]]` list through
`ScriptPlayer` and the operator-side senders, so the nodes receive real `RateCommand` /
`ModeCommand` messages. Vehicles are opened from the configuration as an agent process opens
them (`sim://` vehicles; any other URL is simulated by `sim://` too).

The experiment runner plugs receive-side link emulation in (`EmulatedLinks`, e.g.
`experiment.exchange.EmulatedExchange`): every bus then offers what it receives to an emulated
link, as an agent process's `Bus` does with `--netem`.

One tick at t = k·Δt:

1. the operator ticks at its own rate up to t (each of its ticks on the clock at its time);
2. everything published since the previous tick is delivered (`MemoryNetwork.flush`);
3. every node ticks at t (pump, vehicle, inbox, modes, planner, reference, publish);
4. the trace records the frame and the mode changes.

Deterministic for a seed: no wall clock is read except to report the run's wall time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from swarmform.config import SwarmformConfig, load_config
from swarmform.console.commands import SlotPlanner
from swarmform.console.script import ScriptPlayer, steps_from_config
from swarmform.console.session import OperatorSession
from swarmform.console.status import SwarmStatus
from swarmform.io.metrics import compute_metrics, goal_reached
from swarmform.io.outputs import write_outputs
from swarmform.io.trace import Trace
from swarmform.runtime.clock import ManualClock
from swarmform.runtime.modes import Mode
from swarmform.runtime.node import AgentNode, LinkCounterSource, NodeTick
from swarmform.runtime.vehicle import VehicleEstimate
from swarmform.transport.bus import EmulatedLink
from swarmform.transport.memory import MemoryBus, MemoryNetwork
from swarmform.vehicles import Vehicle, is_sim_url, open_agent_vehicle

FloatArray = NDArray[np.float64]
OPERATOR_ID = "operator"
OPERATOR_SEQ_BASE = 1
"""The simulated console's first sequence number (a real one starts at wall-clock ms)."""


class EmulatedLinks(Protocol):
    """Receive-side link emulation of the simulated swarm, and the statistics it reports."""

    def link(self, src: str, dst: str) -> EmulatedLink: ...

    def phase_s(self, agent_id: str) -> float:
        """Tick phase of an agent (see `transport.memory`): 0 for synchronised ticks."""

    def links_into(self, agent_id: str) -> LinkCounterSource:
        """The counters of the links into `agent_id` (its telemetry's `links`)."""

    def stats(self, network: MemoryNetwork) -> dict[str, Any]:
        """The run's link statistics (merged into metrics.json / results.csv)."""


@dataclass(frozen=True)
class ModeChange:
    time_s: float
    agent_id: str
    mode: Mode


@dataclass(frozen=True)
class SimResult:
    metrics: dict[str, Any]
    trace: Trace
    outputs: list[Path]
    modes: tuple[ModeChange, ...] = ()
    """Every agent's mode at the start and each change after it, in time order."""


class SimSwarm:
    """The simulated swarm: network, nodes, vehicles and the scripted operator on `clock`."""

    def __init__(
        self,
        config: SwarmformConfig,
        clock: ManualClock,
        seed: int,
        exchange: EmulatedLinks | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.ids = config.swarm.agent_ids
        self.network = MemoryNetwork(
            config.swarm.name, clock, track_neighbour_age=exchange is not None
        )
        self.vehicles: list[Vehicle] = []
        self.nodes: list[AgentNode] = []
        for agent_id in self.ids:
            url = config.swarm.agent(agent_id).vehicle
            vehicle = open_agent_vehicle(
                config, agent_id, clock, seed, url if is_sim_url(url) else "sim://"
            )
            bus: MemoryBus = (
                self.network.bus(agent_id)
                if exchange is None
                else self.network.bus(
                    agent_id, link_emulation=exchange.link, link_phase_s=exchange.phase_s(agent_id)
                )
            )
            self.vehicles.append(vehicle)
            links = None if exchange is None else exchange.links_into(agent_id)
            self.nodes.append(AgentNode(config, agent_id, bus, vehicle, clock, links=links))
        self.status = SwarmStatus(self.ids)
        self.operator_bus = self.network.bus(OPERATOR_ID)
        scenario = config.scenario
        self.operator = OperatorSession(
            config.operator,
            self.operator_bus.publish,
            self.status,
            OPERATOR_SEQ_BASE,
            sender_id=OPERATOR_ID,
            script=ScriptPlayer(
                steps_from_config(scenario.step if scenario is not None else ()), clock.now_s()
            ),
            initial_shape=config.swarm.shape,
            slots=SlotPlanner.from_config(config),
            clock=clock,
        )
        # The console sees the agents' liveliness, not their telemetry (encoding and decoding
        # every telemetry message would cost the simulator speed for nothing it shows): it gets
        # no acknowledgements and republishes each mode command until mode_give_up_s, as
        # duplicates every node drops.
        self.operator_bus.subscribe_liveliness(
            lambda agent_id, alive: self.status.on_liveliness(agent_id, alive, clock.now_s())
        )
        for node in self.nodes:
            node.start()
        # A console faster than the nodes would only supersede its own RateCommands before any
        # node reads them: it ticks at its rate, but at most once per control period.
        self._operator_period_s = max(1.0 / config.operator.rate_hz, config.controller.dt_s)
        self._operator_ticks = 0

    def tick(self, t_s: float) -> None:
        """Tick 1–3 of the module doc at `t_s` (not before the previous tick's time)."""
        while self._operator_ticks * self._operator_period_s <= t_s + 1e-9:
            op_s = min(self._operator_ticks * self._operator_period_s, t_s)
            self.clock.sleep_until(op_s)
            self.operator.tick(op_s)
            self._operator_ticks += 1
        self.clock.sleep_until(t_s)
        self.network.flush()
        for node in self.nodes:
            node.stats.record(t_s, t_s)
            node.tick(t_s)

    def finish(self, exchange: EmulatedLinks | None) -> dict[str, Any]:
        """Deliver what is still in flight (so it counts as delivered), close every node and
        bus; the run's link statistics."""
        self.network.flush()
        stats = self._link_stats(exchange)
        for node in self.nodes:
            node.close()
        self.operator_bus.close()
        return stats

    def true_positions_m(self) -> FloatArray:
        return np.array([v.ground_truth_m() for v in self.vehicles])

    def record(self, trace: Trace, t_s: float) -> None:
        """The frame of the tick just run: every node's η, reference, estimate and Σ."""
        ticks: list[NodeTick] = []
        estimates: list[VehicleEstimate] = []
        for node in self.nodes:
            tick = node.last
            if tick is None or tick.estimate is None:  # sim vehicles always estimate
                raise RuntimeError(f"{node.agent_id}: nothing to record at {t_s:g} s")
            ticks.append(tick)
            estimates.append(tick.estimate)
        results = [tick.output.result for tick in ticks]
        trace.append(
            t_s,
            np.array([tick.output.eta for tick in ticks]),
            self.true_positions_m(),
            np.array([e.position_m for e in estimates]),
            np.array([tick.output.reference_m for tick in ticks]),
            np.array([tick.covariance_m2 for tick in ticks]),
            np.array([r is not None and r.diagnostics.projection_acted for r in results]),
            np.array(
                [
                    (r is not None and r.diagnostics.infeasible)
                    or (t.output.safety is not None and t.output.safety.holding)
                    for r, t in zip(results, ticks, strict=True)
                ]
            ),
        )

    def _link_stats(self, exchange: EmulatedLinks | None) -> dict[str, Any]:
        if exchange is not None:
            return exchange.stats(self.network)
        buses = [node.bus for node in self.nodes if isinstance(node.bus, MemoryBus)]
        sent = sum(b.state_stats.offered for b in buses)
        delivered = sum(b.state_stats.decoded for b in buses)
        return {
            "messages_sent": sent,
            "messages_delivered": delivered,
            "messages_dropped": sent - delivered,
        }


def run_scenario(
    config: SwarmformConfig,
    out_dir: Path | None = None,
    exchange: EmulatedLinks | None = None,
    plots: bool = True,
    seed: int | None = None,
) -> SimResult:
    """Fly the scenario of `config` to its end; write outputs into `out_dir` when given."""
    wall_start_s = time.perf_counter()
    seed = config.sim.seed if seed is None else seed
    clock = ManualClock()
    swarm = SimSwarm(config, clock, seed, exchange)
    scenario = config.scenario
    duration_s = scenario.duration_s if scenario is not None else 60.0
    dt_s = config.controller.dt_s
    steps = round(duration_s / dt_s)
    trace = Trace(swarm.ids)
    modes: list[ModeChange] = []
    previous: list[Mode | None] = [None] * len(swarm.nodes)
    for k in range(steps + 1):
        t_s = k * dt_s
        swarm.tick(t_s)
        swarm.record(trace, t_s)
        for i, node in enumerate(swarm.nodes):
            if node.mode is not previous[i]:
                modes.append(ModeChange(t_s, node.agent_id, node.mode))
                previous[i] = node.mode
        if scenario is not None and scenario.end_when_passed:
            reached = goal_reached(scenario.goal, swarm.true_positions_m())
            if reached is not None and bool(reached):
                break
    safety = [node.planner.safety.counters for node in swarm.nodes]
    link_stats = {
        "guard_acted": sum(c.guard_acted for c in safety),
        "hold_ticks": sum(c.hold_ticks for c in safety),
        "shape_refused": sum(c.shape_refused for c in safety),
        **swarm.finish(exchange),
    }
    wall_time_s = time.perf_counter() - wall_start_s
    metrics = compute_metrics(
        trace,
        config,
        wall_time_s=wall_time_s,
        extra={"mode": "inproc", "seed": seed, **link_stats},
    )
    written: list[Path] = []
    if out_dir is not None:
        written = write_outputs(trace, config, metrics, out_dir, plots=plots)
    return SimResult(metrics, trace, written, tuple(modes))


def run_scenario_file(path: str | Path, out_dir: Path | None = None) -> dict[str, Any]:
    """Load a scenario TOML and run it; the metrics dict (used by the benchmarks)."""
    return run_scenario(load_config(path), out_dir=out_dir, plots=out_dir is not None).metrics
