"""Observation (swarmform.io): the observer's trace, positions that are not positions, the
goal verdict, the monitor loop on a manual clock, and the helpers they share."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarmform.config import SwarmformConfig, load_config_text
from swarmform.io.metrics import compute_metrics, goal_reached, summary
from swarmform.io.monitor import run_monitor
from swarmform.io.observer import SwarmObserver
from swarmform.runtime.clock import ManualClock
from swarmform.runtime.stats import percentile
from swarmform.transport.messages import AgentState, Telemetry
from swarmform.transport.sequence import SequenceFilter
from tests.builders import agent_state, swarm_toml, telemetry

SWARM = swarm_toml("obs", "ab")
WITH_GOAL = SWARM + "[scenario]\nduration_s = 5.0\ngoal = { beyond_y_m = 3.0 }\n"


def config(text: str = SWARM) -> SwarmformConfig:
    return load_config_text(text, "obs.toml")


def state(agent_id: str, seq: int, t_s: float, y_m: float, **kw: Any) -> AgentState:
    return agent_state(
        agent_id,
        seq,
        sent_time_s=t_s,
        eta=(0.0, 10.0, 10.0, 0.0, 0.0),
        position_m=(0.0, y_m),
        reference_m=(0.0, y_m),
        **kw,
    )


def observe(cfg: SwarmformConfig, frames: list[tuple[float, float, dict[str, Any]]]) -> Any:
    """Both agents at (0, y_a) and (0, y_b) in every frame; the run's metrics."""
    observer = SwarmObserver(cfg)
    for k, (y_a, y_b, kw) in enumerate(frames):
        t_s = 0.1 * k
        observer.on_state(state("a", k, t_s, y_a, **kw), t_s)
        observer.on_state(state("b", k, t_s, y_b, **kw), t_s)
        assert observer.sample(t_s)
    return compute_metrics(observer.trace, cfg)


def test_placeholders_are_no_positions_and_cause_no_collision() -> None:
    # Before the autopilots report, both agents publish their (here equal) slots.
    placeholder = {"position_valid": False, "true_position_m": (0.0, 0.0)}
    m = observe(config(), [(0.0, 0.0, placeholder)] * 5 + [(0.0, 5.0, {})] * 5)
    assert m["collisions"] == 0
    assert m["min_pair_distance_m"] == pytest.approx(5.0)
    # The same frames taken as positions are a collision: the test can fail.
    assert observe(config(), [(0.0, 0.0, {})] * 5 + [(0.0, 5.0, {})] * 5)["collisions"] == 1


def test_no_known_position_at_all_gives_no_minimum() -> None:
    m = observe(config(), [(0.0, 0.0, {"position_valid": False})] * 3)
    assert m["collisions"] == 0 and m["min_pair_distance_m"] is None


def test_a_run_without_a_goal_is_not_reported_as_passed() -> None:
    m = observe(config(), [(0.0, 5.0, {})] * 3)
    assert m["goal"] == "none"
    assert m["passed"] is None and m["passed_reason"] == "no goal (0 collisions)"
    assert summary(m)["passed"] is None


def test_a_goal_is_passed_only_when_every_drone_is_beyond_it() -> None:
    reached = observe(config(WITH_GOAL), [(0.0, 5.0, {}), (4.0, 9.0, {})])
    assert reached["goal"] == "every drone at y > 3 m"
    assert reached["passed"] is True and reached["time_to_pass_s"] == pytest.approx(0.1)
    one_short = observe(config(WITH_GOAL), [(0.0, 5.0, {}), (2.0, 9.0, {})])
    assert one_short["passed"] is False and one_short["passed_reason"] == "goal not reached"
    unknown = observe(config(WITH_GOAL), [(4.0, 9.0, {"position_valid": False})])
    assert unknown["passed"] is False  # a placeholder beyond the line proves nothing


def test_goal_reached_works_per_frame_and_over_time() -> None:
    goal = config(WITH_GOAL).scenario.goal  # type: ignore[union-attr]
    frames = np.array([[[0.0, 4.0], [1.0, 2.0]], [[0.0, 4.0], [1.0, 3.5]]])
    assert goal_reached(goal, frames).tolist() == [False, True]  # type: ignore[union-attr]
    assert bool(goal_reached(goal, frames[1]))
    assert goal_reached(None, frames) is None


def test_observer_keeps_the_newest_state_and_ignores_strangers() -> None:
    observer = SwarmObserver(config())
    observer.on_state(state("a", 5, 0.0, 1.0), 0.01)
    observer.on_state(state("a", 4, 0.0, 9.0), 0.02)  # reordered: older
    observer.on_state(state("z", 1, 0.0, 9.0), 0.02)  # not in the swarm
    assert observer.records["a"].state is not None
    assert observer.records["a"].state.position_m == (0.0, 1.0)
    assert observer.rejected_unknown == 1
    assert not observer.sample(0.1)  # b has not spoken yet
    assert observer.network_stats()["agents"]["a"]["state_latency_p50_s"] == pytest.approx(0.01)


class MemoryBus:
    """The monitor's side of a bus; the test delivers states through `on_state`."""

    def __init__(self) -> None:
        self.on_state: Callable[[AgentState], None] | None = None

    def subscribe_states(self, callback: Callable[[AgentState], None]) -> None:
        self.on_state = callback

    def subscribe_telemetry(self, callback: Callable[[Telemetry], None]) -> None:
        callback(
            telemetry(
                "a", mode="active", armed=True, airborne=True, tick=10, missed_ticks=2,
                tick_jitter_p99_s=0.001,
            )
        )

    def subscribe_liveliness(self, on_change: Callable[[str, bool], None]) -> None:
        on_change("a", True)


def test_monitor_samples_at_the_control_rate_and_writes_outputs(tmp_path: Path) -> None:
    bus = MemoryBus()
    cfg = config()

    class FeedingClock(ManualClock):
        """Each sleep first delivers both agents' states of that instant."""

        def sleep_until(self, t_s: float) -> None:
            super().sleep_until(t_s)
            assert bus.on_state is not None
            k = round((self.now_s() - 100.0) / cfg.controller.dt_s)
            for agent_id, y_m in (("a", 0.0), ("b", 5.0)):
                bus.on_state(state(agent_id, k, self.now_s(), y_m + 0.1 * k))

    feeding = FeedingClock(100.0)
    metrics = run_monitor(cfg, bus, feeding, tmp_path, threading.Event(), 2.0, plots=False)
    # 20 periods of 0.1 s; the first tick saw no state yet.
    assert metrics["steps"] == 19
    assert metrics["missed_ticks"] == 2 and metrics["collisions"] == 0
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["steps"] == 19
    assert (tmp_path / "trace.csv").read_text().count("\n") == 1 + 19 * 2
    assert "agents" in json.loads((tmp_path / "network.json").read_text())


def test_sequence_filter_drops_reordered_and_hears_a_restart() -> None:
    f = SequenceFilter(restart_after_s=1.0)
    assert f.accept("a", 10, 0.0)
    assert not f.accept("a", 10, 0.1) and not f.accept("a", 3, 0.5)
    assert f.accept("b", 3, 0.5)  # streams are independent
    assert f.accept("a", 3, 1.2)  # silent > 1 s: a restarted sender counts from its base
    assert f.last("a") == 3 and f.ignored == 2 and len(f) == 2
    strict = SequenceFilter()
    assert strict.accept(("a", "b"), 1) and not strict.accept(("a", "b"), 1, 1e9)


def test_percentile_is_nearest_rank() -> None:
    values = [float(v) for v in range(1, 101)]
    assert percentile(values, 0.5) == 51.0
    assert percentile(values, 0.99) == 100.0 and percentile(values, 1.0) == 100.0
    assert percentile([], 0.5) is None


def test_a_silent_agent_is_not_current_and_makes_no_phantom() -> None:
    """Issue 9 item 8: the monitor ages states as the agents do (runtime.stale_after_s)."""
    cfg = config()
    observer = SwarmObserver(cfg)
    for k in range(60):  # 6 s; b stops publishing at 2 s with its last state at a's path
        t_s = 0.1 * k
        observer.on_state(state("a", k, t_s, 0.2 * k), t_s)
        if t_s < 2.0:
            observer.on_state(state("b", k, t_s, 8.0), t_s)
        assert observer.sample(t_s)
    data = observer.trace.arrays()
    silent = np.isnan(data["etas"][:, 1, 0])
    times_s = data["times_s"]
    # Stale once no state came for more than stale_after_s (1 s), as in the agents.
    assert not silent[times_s < 2.9].any() and silent[times_s > 3.0].all()
    assert observer.stale_frames == int(silent.sum())
    m = compute_metrics(observer.trace, cfg)
    # a flies through b's last position at 4 s: no collision with a state 2 s old.
    assert m["collisions"] == 0
    # The same frames with a frozen b are a collision: the check can fail.
    frozen = SwarmObserver(
        config(SWARM + "[runtime]\nstale_after_s = 100.0\nlost_after_s = 100.0\n")
    )
    for k in range(60):
        t_s = 0.1 * k
        frozen.on_state(state("a", k, t_s, 0.2 * k), t_s)
        if t_s < 2.0:
            frozen.on_state(state("b", k, t_s, 8.0), t_s)
        frozen.sample(t_s)
    assert compute_metrics(frozen.trace, frozen.config)["collisions"] == 1


def test_a_seq_far_ahead_does_not_freeze_the_monitor() -> None:
    observer = SwarmObserver(config())
    observer.on_state(state("a", 10**15, 0.0, 0.0), 0.0)
    observer.on_state(state("a", 1, 0.5, 1.0), 0.5)  # dropped: the stream is flowing
    observer.on_state(state("a", 2, 2.0, 3.0), 2.0)  # silent > stale_after_s: a restart
    record = observer.records["a"]
    assert record.state is not None and record.state.position_m == (0.0, 3.0)


def test_the_consensus_error_while_holding_is_taken_from_the_script() -> None:
    from swarmform.io.metrics import holding_mask

    text = (
        SWARM
        + "[scenario]\nduration_s = 5.0\n"
        + '[[scenario.step]]\nat_s = 0.0\ncommand = "activate"\n'
        + "[[scenario.step]]\nat_s = 1.0\nrate = { t_y = 1.0 }\n"
        + "[[scenario.step]]\nat_s = 3.0\nrate = { t_y = 0.0 }\n"
    )
    mask = holding_mask(config(text), np.array([0.0, 0.9, 1.0, 2.9, 3.0, 4.0]))
    assert mask.tolist() == [True, True, False, False, True, True]
