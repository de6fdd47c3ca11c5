"""`swarmform monitor --config CONFIG.toml --out DIR`: watch a swarm, write what `sim` writes.

It subscribes to every agent's state and telemetry and to liveliness. States arrive at
slightly different times per agent, so the monitor samples the latest state of every agent
on a fixed grid at the controller rate (zero-order hold) once all of them have spoken, and
feeds the frames to the same `compute_metrics` and `write_plots` as the in-process
simulator. On top it writes network statistics: per-agent state latency (send → monitor
receive, both on the host's monotonic clock), per-link counters and missed ticks from each
agent's telemetry.

It stops on SIGINT/SIGTERM or after `--duration`, writes its outputs and exits 0.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarmform.apps.common import add_network_arguments, network_from_args, stop_on_signals
from swarmform.config import SwarmformConfig, load_config
from swarmform.io.metrics import compute_metrics
from swarmform.io.trace import Trace
from swarmform.runtime.clock import Clock, WallClock
from swarmform.transport.messages import AgentState, Telemetry

LOG = logging.getLogger("swarmform.monitor")
MAX_LEAD_S = 0.5
"""States older than this are not extrapolated further (the agent would call them stale)."""


@dataclass
class AgentRecord:
    state: AgentState | None = None
    telemetry: Telemetry | None = None
    alive: bool = False
    latencies_s: list[float] = field(default_factory=list)
    states_received: int = 0
    liveliness_lost: int = 0


class SwarmObserver:
    """Turns a stream of states and telemetry into a `Trace` plus network statistics.

    Thread-safe ingestion (`on_state`, `on_telemetry`, `on_liveliness` may be called from
    Zenoh threads); `sample(now_s)` is called on the monitor's own loop.
    """

    def __init__(self, config: SwarmformConfig) -> None:
        self.config = config
        self.ids = config.swarm.agent_ids
        self.records = {agent_id: AgentRecord() for agent_id in self.ids}
        self.trace = Trace(self.ids)
        self._lock = threading.Lock()
        self._first_sample_s: float | None = None
        self.rejected_unknown = 0

    def on_state(self, msg: AgentState, received_s: float) -> None:
        with self._lock:
            record = self.records.get(msg.sender_id)
            if record is None:
                self.rejected_unknown += 1
                return
            if record.state is not None and msg.seq <= record.state.seq:
                return
            record.state = msg
            record.states_received += 1
            if len(record.latencies_s) < 100_000:
                record.latencies_s.append(received_s - msg.sent_time_s)

    def on_telemetry(self, msg: Telemetry) -> None:
        with self._lock:
            record = self.records.get(msg.sender_id)
            if record is not None:
                record.telemetry = msg

    def on_liveliness(self, agent_id: str, alive: bool) -> None:
        with self._lock:
            record = self.records.get(agent_id)
            if record is not None:
                if record.alive and not alive:
                    record.liveliness_lost += 1
                record.alive = alive

    def sample(self, now_s: float) -> bool:
        """Append one frame from every agent's latest state; False until all have spoken.

        Agents publish at their own phase within a tick, so the latest states are up to a
        period (plus the link delay) apart in time. Each is brought to `now_s` with its
        feed-forward rate (the same extrapolation the agents use for each other), so that a
        formation moving in agreement shows no spurious consensus error: η by `ff·lead`,
        positions by the translation part `ff_t·lead` (rotation and scale rates move
        positions too, but far less than translation at these leads).
        """
        with self._lock:
            states = [self.records[i].state for i in self.ids]
        if any(s is None for s in states):
            return False
        ready = [s for s in states if s is not None]
        if self._first_sample_s is None:
            self._first_sample_s = now_s
        leads_s = np.array(
            [
                min(
                    max(now_s - (s.sent_time_s if s.tick_time_s is None else s.tick_time_s), 0.0),
                    MAX_LEAD_S,
                )
                for s in ready
            ]
        )
        rates = np.array([s.eta_rate for s in ready])
        shift_m = rates[:, 3:5] * leads_s[:, None]
        nan2 = (float("nan"), float("nan"))
        self.trace.append(
            now_s - self._first_sample_s,
            np.array([s.eta for s in ready]) + rates * leads_s[:, None],
            np.array([s.true_position_m if s.true_position_m is not None else nan2 for s in ready])
            + shift_m,
            np.array([s.position_m for s in ready]) + shift_m,
            np.array([s.reference_m for s in ready]) + shift_m,
            np.array([s.covariance_matrix_m2 for s in ready]),
            np.array([s.projection_acted for s in ready]),
            np.array([s.infeasible for s in ready]),
        )
        return True

    def network_stats(self) -> dict[str, Any]:
        per_agent: dict[str, Any] = {}
        all_latencies: list[float] = []
        with self._lock:
            for agent_id, record in self.records.items():
                lat = sorted(record.latencies_s)
                all_latencies += lat
                telemetry = record.telemetry
                per_agent[agent_id] = {
                    "states_received": record.states_received,
                    "state_latency_p50_s": _percentile(lat, 0.5),
                    "state_latency_p99_s": _percentile(lat, 0.99),
                    "missed_ticks": telemetry.missed_ticks if telemetry else None,
                    "ticks": telemetry.tick if telemetry else None,
                    "tick_jitter_p99_s": telemetry.tick_jitter_p99_s if telemetry else None,
                    "links": {k: dict(v) for k, v in telemetry.links.items()} if telemetry else {},
                    "rejected": dict(telemetry.rejected) if telemetry else {},
                    "liveliness_lost": record.liveliness_lost,
                    "final_mode": record.state.mode if record.state else None,
                }
        delivered = dropped = 0.0
        for info in per_agent.values():
            for src, counters in info["links"].items():
                if src.startswith("_"):
                    continue
                delivered += counters.get("delivered", 0.0)
                dropped += counters.get("dropped", 0.0) + counters.get("partitioned", 0.0)
        all_latencies.sort()
        return {
            "agents": per_agent,
            "state_latency_p50_s": _percentile(all_latencies, 0.5),
            "state_latency_p99_s": _percentile(all_latencies, 0.99),
            "link_delivered": delivered,
            "link_dropped": dropped,
        }

    def metrics(self, wall_time_s: float) -> dict[str, Any]:
        net = self.network_stats()
        missed = [
            a["missed_ticks"] for a in net["agents"].values() if a["missed_ticks"] is not None
        ]
        ticks = [a["ticks"] for a in net["agents"].values() if a["ticks"] is not None]
        extra = {
            "mode": "processes",
            "state_latency_p50_s": net["state_latency_p50_s"],
            "state_latency_p99_s": net["state_latency_p99_s"],
            "missed_ticks": int(sum(missed)) if missed else None,
            "agent_ticks": int(sum(ticks)) if ticks else None,
            "messages_delivered": net["link_delivered"],
            "messages_dropped": net["link_dropped"],
        }
        return compute_metrics(self.trace, self.config, wall_time_s=wall_time_s, extra=extra)


def _percentile(ordered: list[float], q: float) -> float | None:
    if not ordered:
        return None
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def write_monitor_outputs(
    observer: SwarmObserver, out_dir: Path, wall_time_s: float, plots: bool = True
) -> dict[str, Any]:
    from swarmform.sim.harness import write_outputs

    metrics = observer.metrics(wall_time_s)
    write_outputs(observer.trace, observer.config, metrics, out_dir, plots=plots)
    (out_dir / "network.json").write_text(
        json.dumps(observer.network_stats(), indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    return metrics


def run_monitor(
    config: SwarmformConfig,
    bus: Any,
    clock: Clock,
    out_dir: Path,
    stop: threading.Event,
    duration_s: float | None,
    plots: bool = True,
) -> dict[str, Any]:
    observer = SwarmObserver(config)
    bus.subscribe_states(lambda msg: observer.on_state(msg, clock.now_s()))
    bus.subscribe_telemetry(observer.on_telemetry)
    bus.subscribe_liveliness(observer.on_liveliness)
    period_s = config.controller.dt_s
    start_s = clock.now_s()
    next_s = start_s
    while not stop.is_set():
        now_s = clock.now_s()
        if duration_s is not None and now_s - start_s >= duration_s:
            break
        observer.sample(now_s)
        next_s += period_s
        clock.sleep_until(max(next_s, clock.now_s()))
    return write_monitor_outputs(observer, out_dir, clock.now_s() - start_s, plots)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("out/monitor"))
    parser.add_argument("--duration", type=float, default=None)
    add_network_arguments(parser)
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--log-level", default="INFO")


def run(args: argparse.Namespace) -> int:
    from swarmform.transport.bus import Bus

    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s monitor %(levelname)s %(message)s",
    )
    config = load_config(args.config)
    net = network_from_args(config.network, args)
    stop = stop_on_signals()
    clock = WallClock()
    with Bus(net, swarm=config.swarm.name, node_id="monitor") as bus:
        metrics = run_monitor(config, bus, clock, args.out, stop, args.duration, not args.no_plots)
    LOG.info(
        "wrote %s: %d frames, collisions=%s, min clearance=%s m",
        args.out,
        metrics.get("steps", 0),
        metrics.get("collisions"),
        metrics.get("min_pair_clearance_m"),
    )
    return 0


if __name__ == "__main__":
    from swarmform.apps.cli import main

    raise SystemExit(main(["monitor", *sys.argv[1:]]))
