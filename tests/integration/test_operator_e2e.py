"""Operator console end to end against LIVE agent processes (issue 5 §5).

Every test starts its own router and four `swarmform agent` processes (client mode, sim
vehicles, 10 Hz) under its own swarm name and port, so tests can run in parallel. A test
`Bus` (client of the same router) records what the agents publish. The operator is either
the real `swarmform operator --headless --script` process or, for the TUI test, the
console's own session loop and `OperatorApp` in this process (what `_run_tui` does).

Times: agents, operator and this test share the host's monotonic clock (`WallClock` is
`time.monotonic`), so `sent_time_s` of any message is comparable with `time.monotonic()`.
"""

from __future__ import annotations

import asyncio
import io
import itertools
import math
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from textual.widgets import DataTable, Static

from swarmform import core
from swarmform.config import load_config
from swarmform.config.network import NetworkConfig
from swarmform.console.commands import session_seq_base
from swarmform.console.script import ScriptPlayer, parse_toml_script
from swarmform.console.session import OperatorSession, run_loop
from swarmform.console.status import SwarmStatus
from swarmform.console.tui import OperatorApp
from swarmform.runtime.clock import WallClock
from swarmform.transport.bus import Bus
from swarmform.transport.messages import AgentState, ModeCommand, RateCommand, Telemetry
from tests.builders import script_toml
from tests.conftest import free_port
from tests.integration.swarm_helpers import ROOT, swarmform, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

AGENTS = ("uav1", "uav2", "uav3", "uav4")
DT_S = 0.1
"""Agent control period (controller.rate_hz = 10): an agent sees any change at its next tick."""
HOLD_AFTER_S = 0.5
LOST_AFTER_S = 2.0
OPERATOR_PERIOD_S = 0.05
"""The console publishes RateCommand at the default operator.rate_hz = 20."""
INITIAL_ETA = (0.0, 10.0, 10.0, 0.0, 0.0)


def write_config(tmp_path: Path, swarm: str, failsafe: str = "hold") -> Path:
    """4 sim agents in a grid, no obstacles, 10 Hz; the operator-link times under test."""
    agents = "".join(
        f'[[swarm.agents]]\nid = "{a}"\nradius_m = 0.4\nvehicle = "sim://"\n'
        "covariance = { sigma_m = 0.1 }\n\n"
        for a in AGENTS
    )
    text = (
        f'[swarm]\nname = "{swarm}"\nshape = "grid"\n'
        f"initial_eta = [{', '.join(repr(v) for v in INITIAL_ETA)}]\naltitude_m = 1.3\n\n"
        f"{agents}"
        "[controller]\nrate_hz = 10.0\n\n"
        f"[operator]\nhold_after_s = {HOLD_AFTER_S}\noperator_lost_after_s = {LOST_AFTER_S}\n"
        f'failsafe = "{failsafe}"\n\n'
        "[sim]\nseed = 1\n"
    )
    path = tmp_path / f"{swarm}.toml"
    path.write_text(text, encoding="utf-8")
    load_config(path)  # fail here, not in four subprocesses, if the schema rejects it
    return path


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


@dataclass
class Probe:
    """Everything the agents (and the operator's mode commands) put on the wire, in order."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    states: dict[str, list[AgentState]] = field(default_factory=dict)
    telemetry: dict[str, list[Telemetry]] = field(default_factory=dict)
    modes: list[ModeCommand] = field(default_factory=list)
    operator_sent_s: list[float] = field(default_factory=list)
    """sent_time_s of every operator message (RateCommand or ModeCommand) seen."""
    operator_recv_s: list[float] = field(default_factory=list)

    def on_state(self, msg: AgentState) -> None:
        with self.lock:
            self.states.setdefault(msg.sender_id, []).append(msg)

    def on_telemetry(self, msg: Telemetry) -> None:
        with self.lock:
            self.telemetry.setdefault(msg.sender_id, []).append(msg)

    def on_mode(self, msg: ModeCommand) -> None:
        with self.lock:
            self.modes.append(msg)
            self.operator_sent_s.append(msg.sent_time_s)
            self.operator_recv_s.append(time.monotonic())

    def on_rate(self, msg: RateCommand) -> None:
        with self.lock:
            self.operator_sent_s.append(msg.sent_time_s)
            self.operator_recv_s.append(time.monotonic())

    def states_of(self, agent: str) -> list[AgentState]:
        with self.lock:
            return sorted(self.states.get(agent, []), key=lambda m: m.seq)

    def telemetry_of(self, agent: str) -> list[Telemetry]:
        with self.lock:
            return sorted(self.telemetry.get(agent, []), key=lambda m: m.seq)

    def latest_state(self, agent: str) -> AgentState | None:
        s = self.states_of(agent)
        return s[-1] if s else None

    def latest_telemetry(self, agent: str) -> Telemetry | None:
        t = self.telemetry_of(agent)
        return t[-1] if t else None


class LiveSwarm:
    """A router and four agent processes on 127.0.0.1, plus a recording probe."""

    def __init__(self, tmp_path: Path, failsafe: str = "hold") -> None:
        self.port = free_port()
        self.swarm = f"ope2e{self.port}"
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.config = write_config(tmp_path, self.swarm, failsafe)
        self.logs = tmp_path / "logs"
        self.logs.mkdir(exist_ok=True)
        self.tmp_path = tmp_path
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.probe = Probe()
        self.bus: Bus | None = None
        self.net = ["--mode", "client", "--connect", self.endpoint]

    def start_process(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        log = (self.logs / f"{name}.log").open("wb")
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        log.close()  # the child holds its own descriptor
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text(errors="replace")[-3000:] if path.exists() else ""

    def start(self) -> None:
        self.start_process("router", swarmform("router", "--listen", self.endpoint))
        assert wait_for(lambda: _port_open(self.port), 15.0), self.log("router")
        for agent in AGENTS:
            self.start_process(
                agent, swarmform("agent", "--config", str(self.config), "--id", agent, *self.net)
            )
        self.bus = Bus(
            NetworkConfig(mode="client", connect=[self.endpoint]),
            swarm=self.swarm,
            node_id="e2eprobe",
        )
        self.bus.subscribe_states(self.probe.on_state)
        self.bus.subscribe_telemetry(self.probe.on_telemetry)
        self.bus.subscribe_operator(self.probe.on_rate, self.probe.on_mode)

    def wait_connected(self, timeout_s: float = 25.0) -> None:
        """Every agent reports every other one alive and fresh (the consensus graph is complete)."""

        def ready() -> bool:
            for agent in AGENTS:
                t = self.probe.latest_telemetry(agent)
                others = set(AGENTS) - {agent}
                if t is None or set(t.neighbours) != others:
                    return False
                if not all(n.alive and not n.stale for n in t.neighbours.values()):
                    return False
            return True

        assert wait_for(ready, timeout_s), {
            a: (self.probe.latest_telemetry(a), self.log(a)) for a in AGENTS
        }

    def start_operator(self, script: str, duration_s: float) -> subprocess.Popen[bytes]:
        path = self.tmp_path / "script.toml"
        path.write_text(script, encoding="utf-8")
        return self.start_process(
            "operator",
            swarmform(
                "operator",
                "--config",
                str(self.config),
                "--headless",
                "--script",
                str(path),
                "--duration",
                str(duration_s),
                *self.net,
            ),
        )

    def close(self) -> None:
        try:
            if self.bus is not None:
                self.bus.close()
        finally:
            for proc in self.procs.values():
                if proc.poll() is None:
                    proc.kill()
            for proc in self.procs.values():
                proc.wait(10)


@pytest.fixture
def swarm_factory(tmp_path: Path) -> Iterator[Callable[..., LiveSwarm]]:
    made: list[LiveSwarm] = []

    def make(failsafe: str = "hold") -> LiveSwarm:
        s = LiveSwarm(tmp_path, failsafe)
        made.append(s)
        s.start()
        return s

    try:
        yield make
    finally:
        for s in made:
            s.close()


def etas_at_end(probe: Probe) -> np.ndarray:
    rows = []
    for agent in AGENTS:
        st = probe.latest_state(agent)
        assert st is not None
        rows.append(st.eta_array)
    return np.vstack(rows)


def max_pairwise(etas: np.ndarray) -> float:
    return max(
        float(np.linalg.norm(etas[i] - etas[j]))
        for i in range(len(etas))
        for j in range(i + 1, len(etas))
    )


def slope(states: list[AgentState], index: int, lo: float, hi: float) -> tuple[float, float]:
    """Least-squares d η[index]/dt over the samples with lo < η[index] < hi, and the fraction
    of the scheduled ticks that ran in that window (a skipped tick integrates nothing)."""
    window = [m for m in states if lo < m.eta[index] < hi]
    assert len(window) >= 5, window
    t, y = np.array([(m.sent_time_s, m.eta[index]) for m in window]).T
    ran = (window[-1].seq - window[0].seq) * DT_S / max(t[-1] - t[0], DT_S)
    return float(np.polyfit(t - t[0], y, 1)[0]), min(ran, 1.0)


def median_step(states: list[AgentState], index: int, lo: float, hi: float) -> float:
    """Median change of η[index] from one tick to the next (consecutive seqs, inside lo…hi).

    Independent of the wall clock (missed ticks, load): with identical copies and the same
    command everywhere it is exactly Δt × rate unless the consensus term is biased.
    """
    steps = [
        b.eta[index] - a.eta[index]
        for a, b in itertools.pairwise(states)
        if b.seq == a.seq + 1 and lo < a.eta[index] < hi and lo < b.eta[index] < hi
    ]
    assert len(steps) >= 5, steps
    return float(np.median(steps))


# --------------------------------------------------------------------------- 1


ROTATE_SCALE = script_toml(
    (0, 'command = "activate"'),
    (0.5, "rate = {phi = 0.2}"),
    (3.5, "rate = {s_x = 1.0}"),
    (5.5, "rate = {}"),
)


def test_scripted_operator_rotates_and_scales_the_live_consensus(
    swarm_factory: Callable[..., LiveSwarm],
) -> None:
    live = swarm_factory()
    live.wait_connected()
    operator = live.start_operator(ROTATE_SCALE, duration_s=6.5)
    assert operator.wait(30) == 0, live.log("operator")
    # The operator ended with a zero-rate, deadman-released message; consensus needs a few
    # ticks (|1 − Δt·λ·N| = 0.6 per tick) to erase the copies' residual differences.
    ended_s = time.monotonic()
    assert wait_for(
        lambda: all(
            (s := live.probe.latest_state(a)) is not None and s.sent_time_s > ended_s + 1.0
            for a in AGENTS
        ),
        5.0,
    )
    for agent in AGENTS:
        first = live.probe.states_of(agent)[0]
        assert first.eta == pytest.approx(INITIAL_ETA, abs=1e-9), first

    etas = etas_at_end(live.probe)
    mean = etas.mean(axis=0)
    # Each rate edge reaches an agent at its next 10 Hz tick (≤ Δt after arrival, latency is
    # ~1 ms on loopback) and both edges of a step shift by about the same amount, so the
    # integrated change is off by at most about one tick of the rate: 0.02 rad for φ, 0.1 for
    # s_x (plus one lost Δt·rate per missed tick under load). The stream never pauses, so
    # hold_after_s never comes into play; keeping a rate for it after a step would add
    # hold_after_s × rate (0.1 rad, 0.5), which these tolerances exclude.
    missed = {
        a: (t.missed_ticks if (t := live.probe.latest_telemetry(a)) else None) for a in AGENTS
    }
    # A missed tick is skipped, not integrated (fixed-step controller): each one an agent
    # missed costs it Δt·rate, which consensus then shares out among the copies.
    worst_missed = max((m for m in missed.values() if m is not None), default=0)
    assert mean[0] == pytest.approx(0.2 * 3.0, abs=0.05 + worst_missed * DT_S * 0.2), (
        mean,
        missed,
    )
    assert mean[1] == pytest.approx(10.0 + 1.0 * 2.0, abs=0.15 + worst_missed * DT_S * 1.0), (
        mean,
        missed,
    )
    assert mean[2:] == pytest.approx(INITIAL_ETA[2:], abs=0.02), mean
    # The copies agree again once the commands stop.
    assert max_pairwise(etas) < 0.01, etas

    # The consensus η *followed* the command while it was applied (not only at the end):
    # in wall-clock time, scaled by the share of ticks that ran (a skipped tick integrates
    # nothing) …
    for agent in AGENTS:
        states = live.probe.states_of(agent)
        for index, lo, hi, rate in ((0, 0.1, 0.5, 0.2), (1, 10.4, 11.6, 1.0)):
            measured, ran = slope(states, index, lo, hi)
            assert measured == pytest.approx(rate * ran, rel=0.1), (agent, index, ran)
        # … and tick by tick exactly Δt·rate: neighbours' copies, extrapolated to now with
        # their feed-forward rate, equal the own copy, so consensus neither drags nor pushes.
        # (Before the agent stamped AgentState at the tick time, every copy arrived ~1 ms
        # "younger" than it was, and the swarm turned at 0.197 instead of 0.2 rad/s.)
        assert median_step(states, 0, 0.1, 0.5) == pytest.approx(0.2 * DT_S, rel=0.005)
        # (Not asserted for s_x: its phase starts as φ stops, the agents switch up to Δt apart,
        # and under CPU load the copies' consensus corrections move its median by a few %.)
        assert all(m.mode == "active" for m in states[-5:])


# --------------------------------------------------------------------------- 2


ROTATE_FOREVER = script_toml((0, 'command = "activate"'), (0.3, "rate = {phi = 0.2}"))


def tick_of(state: AgentState) -> float:
    """The tick a state was computed at (its send time when the sender does not say)."""
    return state.tick_time_s if state.tick_time_s is not None else state.sent_time_s


@pytest.mark.parametrize("failsafe", ["hold", "land"])
def test_killed_operator_agents_hold_then_run_the_failsafe(
    swarm_factory: Callable[..., LiveSwarm], failsafe: str
) -> None:
    live = swarm_factory(failsafe)
    live.wait_connected()
    operator = live.start_operator(ROTATE_FOREVER, duration_s=60.0)

    def rotating() -> bool:
        for agent in AGENTS:
            s = live.probe.latest_state(agent)
            if s is None or s.mode != "active" or s.eta_rate[0] != pytest.approx(0.2):
                return False
            if s.eta[0] < 0.1:
                return False
        return True

    assert wait_for(rotating, 20.0), live.log("operator")
    for agent in AGENTS:
        t = live.probe.latest_telemetry(agent)
        assert t is not None and not t.operator_failsafe and t.mode == "active"
    before_kill_s = time.monotonic()
    operator.send_signal(signal.SIGKILL)  # mid-command: no closing zero-rate message
    operator.wait(5)
    # The agents' timers start at the operator's last message, which this probe saw too (same
    # router, same host clock): bounds from it rather than from the kill instant, so an
    # operator stalled by load just before the kill cannot make the lower bounds fail.
    with live.probe.lock:
        last_sent_s = max(live.probe.operator_sent_s)
        last_recv_s = max(live.probe.operator_recv_s)
    assert before_kill_s - 0.5 < last_sent_s <= last_recv_s
    # An agent may have missed the last best-effort sample (then its timer started a period
    # earlier); an agent acts at its first tick past the threshold, judged on its own tick
    # record (a tick the loaded host starts late is late for any threshold alike).
    lower_s = last_sent_s - OPERATOR_PERIOD_S
    # Its receipt of that sample may lag the probe's: on 2 shared cores a process can be
    # starved ~0.3 s while other tests spawn theirs; still far from the 0.5 s / 2 s thresholds.
    upper_s = last_recv_s + 0.3
    mode = f"failsafe_{failsafe}"

    def in_failsafe() -> bool:
        return all((s := live.probe.latest_state(a)) is not None and s.mode == mode for a in AGENTS)

    assert wait_for(in_failsafe, LOST_AFTER_S + 3.0), {
        a: live.probe.latest_state(a) for a in AGENTS
    }

    def telemetry_says_failsafe() -> bool:
        return all(
            (t := live.probe.latest_telemetry(a)) is not None
            and t.operator_failsafe
            and t.mode == mode
            and t.sent_time_s > before_kill_s
            for a in AGENTS
        )

    assert wait_for(telemetry_says_failsafe, 2.0)  # telemetry comes at 2 Hz

    def frozen_long_enough() -> bool:
        return all(sum(m.mode == mode for m in live.probe.states_of(a)) >= 5 for a in AGENTS)

    assert wait_for(frozen_long_enough, 2.0)  # ≥ 5 ticks in the failsafe to compare

    def first_tick_past(after: list[AgentState], k: int, threshold_s: float) -> bool:
        """State k is of the agent's first tick at or after the threshold window: its own
        tick is past the lower end, the one before it not past the upper end."""
        return tick_of(after[k]) > lower_s + threshold_s and (
            k == 0 or tick_of(after[k - 1]) <= upper_s + threshold_s
        )

    for agent in AGENTS:
        after = [m for m in live.probe.states_of(agent) if m.sent_time_s > before_kill_s]
        k_zero = next(k for k, m in enumerate(after) if m.eta_rate == (0.0,) * 5)
        k_entered = next(k for k, m in enumerate(after) if m.mode == mode)
        zero, entered = after[k_zero], after[k_entered]
        # 1. hold: the stale rate is applied until it is hold_after_s old, then zero — not
        # before (SIGKILL sent no release) and not later than the first tick after.
        assert first_tick_past(after, k_zero, HOLD_AFTER_S), (
            agent,
            [tick_of(m) - last_sent_s for m in after[max(k_zero - 1, 0) : k_zero + 1]],
        )
        assert zero.mode == "active"
        # η stopped changing: past the zero-rate tick (+ 3 ticks for the copies' consensus
        # residue, the agents zeroed up to Δt apart) φ stays put until the failsafe …
        held = [m for m in after if zero.sent_time_s + 0.3 <= m.sent_time_s < entered.sent_time_s]
        assert len(held) >= 5, (agent, len(held))
        phis = [m.eta[0] for m in held]
        assert max(phis) - min(phis) < 0.01, (agent, phis)  # only consensus residue
        assert all(m.eta_rate == (0.0,) * 5 and m.mode == "active" for m in held)
        # 2. failsafe: after operator_lost_after_s without any operator message.
        assert first_tick_past(after, k_entered, LOST_AFTER_S), (
            agent,
            [tick_of(m) - last_sent_s for m in after[max(k_entered - 1, 0) : k_entered + 1]],
        )
        # In the failsafe η is frozen exactly (the planner no longer steps).
        frozen = [m for m in after if m.sent_time_s >= entered.sent_time_s]
        assert len(frozen) >= 5
        assert all(m.eta == entered.eta and m.mode == mode for m in frozen), agent
    etas = etas_at_end(live.probe)
    assert max_pairwise(etas) < 0.01, etas


# --------------------------------------------------------------------------- 3


SHAPE_LINE = script_toml((0, 'command = "activate"'), (0.5, 'command = "shape"\nshape = "line"'))


def base_point(state: AgentState) -> np.ndarray:
    """The agent's base coordinate c_i recovered from its reference: S⁻¹ R(−φ) (q − t) (eq. 2)."""
    phi, sx, sy, tx, ty = state.eta
    c, s = math.cos(phi), math.sin(phi)
    dx, dy = state.reference_m[0] - tx, state.reference_m[1] - ty
    return np.array([(c * dx + s * dy) / sx, (-s * dx + c * dy) / sy])


def test_shape_change_is_applied_by_all_agents_at_the_same_instant(
    swarm_factory: Callable[..., LiveSwarm],
) -> None:
    """Every agent starts the same morph (the console's slot assignment) at the agreed
    instant, blends its reference continuously (no teleport, issue 9) and ends on the line."""
    live = swarm_factory()
    live.wait_connected()
    operator = live.start_operator(SHAPE_LINE, duration_s=30.0)
    grid = core.make_shape("grid", len(AGENTS), 1.0)
    line = core.make_shape("line", len(AGENTS), 1.0)

    def shape_commands() -> list[ModeCommand]:
        with live.probe.lock:
            return [m for m in live.probe.modes if m.command == "shape"]

    assert wait_for(lambda: bool(shape_commands()), 10.0), live.log("operator")
    command = shape_commands()[0]
    slot = list(command.assignment) if command.assignment is not None else list(range(4))
    assert sorted(slot) == [0, 1, 2, 3]

    def on_line(agent: str) -> bool:
        s = live.probe.latest_state(agent)
        i = AGENTS.index(agent)
        return s is not None and bool(np.allclose(base_point(s), line[slot[i]], atol=1e-6))

    assert wait_for(lambda: all(on_line(a) for a in AGENTS), 20.0), live.log("operator")
    cmds = shape_commands()
    assert {m.shape for m in cmds} == {"line"}
    assert len({m.seq for m in cmds}) == 1  # retries repeat the same seq
    effective_s = command.effective_time_s
    assert effective_s is not None

    for agent in AGENTS:
        i = AGENTS.index(agent)
        states = live.probe.states_of(agent)
        points = [base_point(m) for m in states]
        k = next(k for k, p in enumerate(points) if not np.allclose(p, grid[i], atol=1e-6))
        end = next(k for k, p in enumerate(points) if np.allclose(p, line[slot[i]], atol=1e-6))
        assert 0 < k <= end
        # Before: the grid; then a blend that never jumps; from its end on: the line.
        assert all(np.allclose(p, grid[i], atol=1e-6) for p in points[:k])
        assert all(np.allclose(p, line[slot[i]], atol=1e-6) for p in points[end:])
        span = float(np.linalg.norm(line[slot[i]] - grid[i]))
        steps = np.linalg.norm(np.diff(np.array(points[k - 1 : end + 1]), axis=0), axis=1)
        assert float(steps.max()) < 0.5 * span + 1e-9, (agent, steps)  # a morph, not a jump
        # The morph started at this agent's first tick at or after the agreed instant (the
        # effective time on the operator clock + the minimum one-way delay, ~1 ms here), on the
        # agent's own tick record: a tick the host delays (a loaded CI machine) is late on the
        # wall clock for every agent alike, and is not what this test is about.
        tick_s = [tick_of(m) for m in states]
        assert tick_s[k - 1] < effective_s + 0.02 and tick_s[k] >= effective_s - 0.02, (
            agent, tick_s[k - 1] - effective_s, tick_s[k] - effective_s
        )
    ys = [base_point(s)[1] for a in AGENTS if (s := live.probe.latest_state(a)) is not None]
    assert max(ys) - min(ys) < 1e-6, ys
    # None applied it late (on receipt, at an instant of its own): the lead covered delivery.
    late = {a: t.late_commands for a in AGENTS if (t := live.probe.latest_telemetry(a))}
    assert set(late) == set(AGENTS) and not any(late.values()), late
    # … and each acknowledged the command in its telemetry, so the console stops retrying.
    seq = command.seq
    assert wait_for(
        lambda: all(
            (t := live.probe.latest_telemetry(a)) is not None
            and t.last_mode_seq_acked is not None
            and t.last_mode_seq_acked >= seq
            for a in AGENTS
        ),
        3.0,
    )
    operator.send_signal(signal.SIGTERM)
    assert operator.wait(10) == 0, live.log("operator")


# --------------------------------------------------------------------------- 4


TUI_SCRIPT = script_toml((0, 'command = "activate"'), (0.5, "rate = {t_y = 0.5, phi = 0.05}"))


def screen_text(app: OperatorApp) -> str:
    """Plain-text rendering of the current screen (what export_screenshot does, as text)."""
    width, height = app.size
    console = Console(
        width=width,
        height=height,
        file=io.StringIO(),
        force_terminal=True,
        color_system=None,
        record=True,
        legacy_windows=False,
        safe_box=False,
    )
    console.print(app.screen._compositor.render_update(full=True))
    return console.export_text()


async def until(
    pause: Callable[[float], object], predicate: Callable[[], bool], t_s: float
) -> bool:
    deadline = time.monotonic() + t_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await pause(0.05)  # type: ignore[misc]
    return predicate()


def test_tui_against_live_agents_fills_and_warns_when_one_is_killed(
    swarm_factory: Callable[..., LiveSwarm], tmp_path: Path
) -> None:
    live = swarm_factory()
    live.wait_connected()
    config = load_config(live.config)
    clock = WallClock()
    status = SwarmStatus(AGENTS)
    console_bus = Bus(
        NetworkConfig(mode="client", connect=[live.endpoint]), swarm=live.swarm, node_id="operator"
    )
    stop = threading.Event()
    loop: threading.Thread | None = None
    session: OperatorSession | None = None
    out_dir = Path(os.environ.get("SWARMFORM_TUI_SNAPSHOT_DIR", tmp_path))
    texts: list[str] = []
    try:
        console_bus.subscribe_states(lambda m: status.on_state(m, clock.now_s()))
        console_bus.subscribe_telemetry(lambda m: status.on_telemetry(m, clock.now_s()))
        console_bus.subscribe_liveliness(
            lambda a, alive: status.on_liveliness(a, alive, clock.now_s())
        )
        session = OperatorSession(
            config.operator,
            console_bus.publish,
            status,
            session_seq_base(time.time()),
            script=ScriptPlayer(parse_toml_script(TUI_SCRIPT), clock.now_s()),
            initial_shape=config.swarm.shape,
        )
        loop = threading.Thread(target=run_loop, args=(session, clock, stop), daemon=True)
        loop.start()
        app = OperatorApp(status, clock.now_s, live.swarm, stop=stop)

        async def drive() -> None:
            async with app.run_test(size=(160, 30)) as pilot:
                # The screen is composed on the app's loop: on a loaded host, not yet here.
                while not app.query("#agents"):
                    await pilot.pause(0.05)
                table = app.query_one("#agents", DataTable)
                warnings = app.query_one("#warnings", Static)

                def filled() -> bool:
                    snap = app.last_snapshot
                    return (
                        table.row_count == len(AGENTS)
                        and snap is not None
                        and snap.operator.last_mode_seq is not None
                        and all(
                            r.alive
                            and r.mode == "active"
                            and r.telemetry_age_s is not None
                            and r.mode_seq_acked == snap.operator.last_mode_seq
                            for r in snap.rows
                        )
                        and snap.operator.commanded_rate[4] == 0.5
                    )

                assert await until(pilot.pause, filled, 15.0), app.last_snapshot
                assert await until(pilot.pause, lambda: "no warnings" in str(warnings.render()), 5)
                for agent in AGENTS:
                    assert str(table.get_cell(agent, "alive")) == "alive"
                    assert str(table.get_cell(agent, "ack")) == "ok"
                    assert str(table.get_cell(agent, "mode")) == "active"
                await pilot.pause(0.5)  # one more refresh with moving η for the snapshot
                texts.append(screen_text(app))
                app.save_screenshot("tui_snapshot.svg", str(out_dir))

                live.procs["uav4"].send_signal(signal.SIGKILL)

                def lost() -> bool:
                    text = str(warnings.render())
                    return (
                        "uav4: agent lost (liveliness token gone)" in text
                        and str(table.get_cell("uav4", "alive")) == "LOST"
                    )

                assert await until(pilot.pause, lost, 5.0), str(warnings.render())

                def survivors_noticed() -> bool:
                    text = str(warnings.render())
                    return all(f"{a}: stale neighbour uav4" in text for a in AGENTS[:3])

                # Agents report it through telemetry (2 Hz) once their own liveliness sees it.
                assert await until(pilot.pause, survivors_noticed, 5.0), str(warnings.render())
                assert table.row_count == len(AGENTS)
                texts.append(screen_text(app))
                app.save_screenshot("tui_snapshot_agent_lost.svg", str(out_dir))

        asyncio.run(drive())
    finally:
        stop.set()
        if loop is not None:
            loop.join(5)
        if session is not None:
            session.close(clock.now_s())
        console_bus.close()
    header = "swarmform operator TUI against 4 live agent processes (textual pilot, 160x30)\n"
    (out_dir / "tui_snapshot.txt").write_text(
        header
        + "\n--- all agents alive ---\n"
        + texts[0]
        + "\n--- after SIGKILL of uav4 ---\n"
        + texts[1],
        encoding="utf-8",
    )
    assert all(a in texts[0] for a in AGENTS)
    assert "agent lost" in texts[1]
