"""The data model behind the status TUI: a thread-safe aggregate of swarm messages.

Zenoh delivers AgentState, Telemetry and liveliness events on its own threads;
the TUI renders at ~5 Hz on the event loop. `SwarmStatus` takes the former under
a lock and hands the latter an immutable `SwarmSnapshot`, so rendering never
sees a half-updated agent and no widget is touched from a Zenoh thread.
All ages are measured on the console's clock at receipt (senders' clocks are
not comparable across hosts).
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# STATE_LATENCY_KEY's home is transport.messages; re-exported for the agent and bench/runtime.py.
from swarmform.transport.messages import STATE_LATENCY_KEY as STATE_LATENCY_KEY
from swarmform.transport.messages import AgentState, Telemetry
from swarmform.transport.sequence import SequenceFilter

FloatArray = NDArray[np.float64]
STATE_STALE_AFTER_S = 1.0
"""An agent whose AgentState is older than this is shown stale (its loop runs at ≥ 10 Hz)."""
TELEMETRY_STALE_AFTER_S = 3.0
"""Telemetry comes at ~2 Hz; older than this means the agent stopped reporting."""
WAITING_FOR_TAKEOFF_AFTER_S = 3.0
"""An agent `active` on the ground and disarmed this long is waiting for a `takeoff` (shorter
spells are the moment between the operator's takeoff and the vehicle arming)."""
GROUND_MODES = frozenset({"landing", "landed", "failsafe_land"})
"""Modes after which `activate` needs a confirmation on the console (see session)."""
URGENT_MARKS = (
    "agent lost",
    "AUTOPILOT TOOK OVER",
    "HOLDING",
    "operator failsafe",
    "separation guard acted",
    ": fault: ",
)
"""Warnings containing one of these come first on the console: they need the operator now."""


@dataclass(frozen=True)
class AgentRow:
    """Everything the table shows for one agent (None = not known yet)."""

    agent_id: str
    alive: bool | None
    mode: str | None
    armed: bool | None
    airborne: bool | None
    eta: tuple[float, ...] | None
    consensus_distance: float | None
    loss_pct: float | None
    latency_ms: float | None
    min_margin_m: float | None
    constraint_active: bool
    infeasible: bool
    missed_ticks: int | None
    state_age_s: float | None
    telemetry_age_s: float | None
    mode_seq_acked: int | None
    operator_failsafe: bool
    stale_neighbours: tuple[str, ...]
    agent_warnings: tuple[str, ...]
    holding: bool = False
    infeasible_reason: str | None = None
    infeasible_pairs: tuple[str, ...] = ()
    guard_acted: int | None = None
    guard_neighbours: tuple[str, ...] = ()
    shape_refused: int = 0
    late_commands: int = 0
    """Timed commands (shape changes) that reached the agent after their instant: it applied
    them on receipt, not at the instant the others did."""
    morph_progress: float | None = None
    altitude_m: float | None = None
    position_m: tuple[float, float] | None = None
    """Where the agent is (true position when its vehicle is simulated, else its estimate);
    None while it has no estimate."""
    waiting_for_takeoff: bool = False
    """`active` on the ground, disarmed, for WAITING_FOR_TAKEOFF_AFTER_S: nobody took off."""
    takeover: str | None = None
    """Why the drone's autopilot flies it on its own (`Telemetry.takeover`); None: it does not."""


@dataclass(frozen=True)
class OperatorView:
    """What the console itself is doing (set by the control loop)."""

    shape: str = "?"
    commanded_rate: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    raw_rate: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    deadman_held: bool = False
    controls: Mapping[str, float] = field(default_factory=dict)
    device: str = "none"
    device_connected: bool = True
    device_warning: str | None = None
    last_command: str | None = None
    unacked: tuple[str, ...] = ()
    script: str | None = None
    last_mode_seq: int | None = None
    """Seq of the newest ModeCommand issued (agents that acked less are behind)."""
    prompt: str | None = None
    """A question the console waits for the operator to answer (a confirmation)."""
    hint: str | None = None
    """What the operator should do now to get what the controls ask for (the deadman)."""


@dataclass(frozen=True)
class SwarmSnapshot:
    """An immutable view for rendering."""

    time_s: float
    rows: tuple[AgentRow, ...]
    consensus_eta: tuple[float, ...] | None
    operator: OperatorView
    warnings: tuple[str, ...]


@dataclass
class _Agent:
    alive: bool | None = None
    state: AgentState | None = None
    state_recv_s: float | None = None
    telemetry: Telemetry | None = None
    telemetry_recv_s: float | None = None
    lost_at_s: float | None = None
    grounded_since_s: float | None = None
    """Since when its telemetry says `active`, on the ground and disarmed (None: it does not)."""


def _grounded(t: Telemetry) -> bool:
    return t.mode == "active" and not t.airborne and not t.armed


def natural_key(agent_id: str) -> tuple[object, ...]:
    """Sort a2 before a10 (ids usually end in a number)."""
    parts = re.split(r"(\d+)", agent_id)
    return tuple(int(p) if p.isdigit() else p for p in parts)


def _wrap_pi(x: float) -> float:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


def link_loss_and_latency(
    links: Mapping[str, Mapping[str, float]],
) -> tuple[float | None, float | None]:
    """Aggregate per-link receive counters → (loss %, latency ms) over all incoming links.

    Loss = dropped / sent over the emulated links. Latency: the agent's measured state
    latency (send → its receipt, p50) when it reports one, which includes any emulated
    delay; else the delivered-weighted mean of the emulated links' mean delay.
    """
    emulated = {k: c for k, c in links.items() if not k.startswith("_")}
    sent = sum(float(c.get("sent", 0.0)) for c in emulated.values())
    dropped = sum(float(c.get("dropped", 0.0)) for c in emulated.values())
    delivered = sum(float(c.get("delivered", 0.0)) for c in emulated.values())
    loss = 100.0 * dropped / sent if sent > 0 else None
    measured = links.get(STATE_LATENCY_KEY, {}).get("p50_s")
    if measured is not None:
        return loss, 1000.0 * float(measured)
    weighted = sum(
        float(c.get("delivered", 0.0)) * float(c.get("mean_delay_s", 0.0))
        for c in emulated.values()
    )
    latency = 1000.0 * weighted / delivered if delivered > 0 else None
    return loss, latency


def _where(state: AgentState | None) -> tuple[float, float] | None:
    if state is None or not state.position_valid:
        return None
    p = state.true_position_m if state.true_position_m is not None else state.position_m
    return (float(p[0]), float(p[1]))


class SwarmStatus:
    """Thread-safe aggregate of what the swarm reports. Feed it; `snapshot(now_s)` to render."""

    def __init__(
        self,
        expected_agents: Iterable[str] = (),
        state_stale_after_s: float = STATE_STALE_AFTER_S,
        telemetry_stale_after_s: float = TELEMETRY_STALE_AFTER_S,
    ) -> None:
        self._lock = threading.Lock()
        self._agents: dict[str, _Agent] = {a: _Agent() for a in expected_agents}
        self._state_stale_s = state_stale_after_s
        # An agent silent for longer than "stale" may have restarted and count from a new base.
        self._sequences = SequenceFilter(restart_after_s=state_stale_after_s)
        self._telemetry_stale_s = telemetry_stale_after_s
        self._operator = OperatorView()
        self._extra_warnings: tuple[str, ...] = ()

    def _agent(self, agent_id: str) -> _Agent:
        a = self._agents.get(agent_id)
        if a is None:
            a = self._agents[agent_id] = _Agent()
        return a

    # ------------------------------------------------------------ ingestion (any thread)
    def on_state(self, msg: AgentState, now_s: float) -> None:
        with self._lock:
            a = self._agent(msg.sender_id)
            if self._sequences.accept(msg.sender_id, msg.seq, now_s):
                a.state = msg
                a.state_recv_s = now_s

    def on_telemetry(self, msg: Telemetry, now_s: float) -> None:
        with self._lock:
            a = self._agent(msg.sender_id)
            a.telemetry = msg
            a.telemetry_recv_s = now_s
            if not _grounded(msg):
                a.grounded_since_s = None
            elif a.grounded_since_s is None:
                a.grounded_since_s = now_s

    def on_liveliness(self, agent_id: str, alive: bool, now_s: float) -> None:
        with self._lock:
            a = self._agent(agent_id)
            a.alive = alive
            a.lost_at_s = None if alive else now_s

    def set_operator(self, view: OperatorView, warnings: Iterable[str] = ()) -> None:
        with self._lock:
            self._operator = view
            self._extra_warnings = tuple(warnings)

    def live_agents(self) -> list[str]:
        """Agents whose liveliness token is present (for ack tracking)."""
        with self._lock:
            return sorted((k for k, a in self._agents.items() if a.alive), key=natural_key)

    def mean_scale(self) -> tuple[float, float] | None:
        """Mean (s_x, s_y) of the agents' latest copies of eta (None before any state): the
        scale the console's slot assignment is computed at."""
        with self._lock:
            scales = [a.state.eta[1:3] for a in self._agents.values() if a.state is not None]
        if not scales:
            return None
        m = np.mean(np.array(scales, dtype=np.float64), axis=0)
        return float(m[0]), float(m[1])
    def modes(self) -> dict[str, str | None]:
        """Each agent's latest reported mode (telemetry's, else its state's)."""
        with self._lock:
            return {
                k: a.telemetry.mode
                if a.telemetry is not None
                else (a.state.mode if a.state is not None else None)
                for k, a in self._agents.items()
            }

    def acks(self) -> dict[str, int | None]:
        with self._lock:
            return {
                k: (a.telemetry.last_mode_seq_acked if a.telemetry is not None else None)
                for k, a in self._agents.items()
            }

    def acked_seqs(self) -> dict[str, tuple[int, ...]]:
        """The exact mode-command seqs each agent acknowledged in its newest telemetry."""
        with self._lock:
            return {
                k: (a.telemetry.mode_seqs_acked if a.telemetry is not None else ())
                for k, a in self._agents.items()
            }

    # ------------------------------------------------------------ rendering (UI thread)
    def snapshot(self, now_s: float) -> SwarmSnapshot:
        with self._lock:
            agents = {
                k: _Agent(
                    a.alive,
                    a.state,
                    a.state_recv_s,
                    a.telemetry,
                    a.telemetry_recv_s,
                    a.lost_at_s,
                    a.grounded_since_s,
                )
                for k, a in self._agents.items()
            }
            operator = self._operator
            extra = self._extra_warnings
        fresh_etas = [
            a.state.eta_array
            for a in agents.values()
            if a.state is not None
            and a.state_recv_s is not None
            and now_s - a.state_recv_s <= self._state_stale_s
            and a.alive is not False
        ]
        consensus: FloatArray | None = None
        if fresh_etas:
            m = np.vstack(fresh_etas)
            consensus = m.mean(axis=0)
            consensus[0] = math.atan2(float(np.sin(m[:, 0]).mean()), float(np.cos(m[:, 0]).mean()))
        rows: list[AgentRow] = []
        warnings: list[str] = []
        for agent_id in sorted(agents, key=natural_key):
            a = agents[agent_id]
            st, tm = a.state, a.telemetry
            state_age = None if a.state_recv_s is None else now_s - a.state_recv_s
            tel_age = None if a.telemetry_recv_s is None else now_s - a.telemetry_recv_s
            dist: float | None = None
            if st is not None and consensus is not None:
                d = st.eta_array - consensus
                d[0] = _wrap_pi(float(d[0]))
                dist = float(np.linalg.norm(d))
            loss, latency = (None, None) if tm is None else link_loss_and_latency(tm.links)
            stale = (
                ()
                if tm is None
                else tuple(sorted(k for k, n in tm.neighbours.items() if n.stale or not n.alive))
            )
            row = AgentRow(
                agent_id=agent_id,
                alive=a.alive,
                mode=tm.mode if tm is not None else (st.mode if st is not None else None),
                armed=None if tm is None else tm.armed,
                airborne=tm.airborne
                if tm is not None
                else (st.airborne if st is not None else None),
                eta=None if st is None else tuple(st.eta),
                consensus_distance=dist,
                loss_pct=loss,
                latency_ms=latency,
                min_margin_m=None if tm is None else tm.min_margin_m,
                constraint_active=False if tm is None else tm.constraint_active,
                infeasible=False if tm is None else tm.infeasible,
                missed_ticks=None if tm is None else tm.missed_ticks,
                state_age_s=state_age,
                telemetry_age_s=tel_age,
                mode_seq_acked=None if tm is None else tm.last_mode_seq_acked,
                operator_failsafe=False if tm is None else tm.operator_failsafe,
                stale_neighbours=stale,
                agent_warnings=() if tm is None else tuple(tm.warnings),
                holding=False if tm is None else tm.holding,
                infeasible_reason=None if tm is None else tm.infeasible_reason,
                infeasible_pairs=() if tm is None else tuple(tm.infeasible_pairs),
                guard_acted=None if tm is None else tm.guard_acted,
                guard_neighbours=() if tm is None else tuple(tm.guard_neighbours),
                shape_refused=0 if tm is None else tm.shape_refused,
                late_commands=0 if tm is None else tm.late_commands,
                morph_progress=None if tm is None else tm.morph_progress,
                altitude_m=None if tm is None else tm.altitude_m,
                position_m=_where(st),
                waiting_for_takeoff=a.grounded_since_s is not None
                and now_s - a.grounded_since_s >= WAITING_FOR_TAKEOFF_AFTER_S,
                takeover=None if tm is None else tm.takeover,
            )
            rows.append(row)
            warnings.extend(self._row_warnings(row))
        if operator.device_warning:
            warnings.append(f"input: {operator.device_warning}")
        warnings.extend(extra)
        # A console shows the first lines of a long list: what needs the operator now first
        # (a drone lost, taken over, holding, in failsafe, guarded), everything else after.
        warnings.sort(key=lambda w: not any(mark in w for mark in URGENT_MARKS))
        return SwarmSnapshot(
            time_s=now_s,
            rows=tuple(rows),
            consensus_eta=None if consensus is None else tuple(float(x) for x in consensus),
            operator=operator,
            warnings=tuple(warnings),
        )

    def _row_warnings(self, r: AgentRow) -> list[str]:
        """One agent's warnings; the ones containing an `URGENT_MARKS` entry go first."""
        out: list[str] = []
        if r.alive is False:
            out.append(f"{r.agent_id}: agent lost (liveliness token gone)")
        elif r.alive is None and r.state_age_s is None and r.telemetry_age_s is None:
            out.append(f"{r.agent_id}: never seen")
        if (
            r.alive is not False
            and r.state_age_s is not None
            and r.state_age_s > self._state_stale_s
        ):
            out.append(f"{r.agent_id}: state stale ({r.state_age_s:.1f} s)")
        if (
            r.alive is not False
            and r.telemetry_age_s is not None
            and r.telemetry_age_s > self._telemetry_stale_s
        ):
            out.append(f"{r.agent_id}: telemetry stale ({r.telemetry_age_s:.1f} s)")
        if r.stale_neighbours:
            out.append(f"{r.agent_id}: stale neighbour {', '.join(r.stale_neighbours)}")
        if r.operator_failsafe:
            out.append(f"{r.agent_id}: operator failsafe")
        if r.takeover is not None:
            out.append(f"{r.agent_id}: AUTOPILOT TOOK OVER: {r.takeover}")
        if r.holding:
            pairs = f" ({', '.join(r.infeasible_pairs)})" if r.infeasible_pairs else ""
            out.append(f"{r.agent_id}: HOLDING, {r.infeasible_reason or 'infeasible'}{pairs}")
        elif r.infeasible:
            out.append(f"{r.agent_id}: constraints infeasible")
        if r.guard_acted:
            near = f" for {', '.join(r.guard_neighbours)}" if r.guard_neighbours else ""
            out.append(f"{r.agent_id}: separation guard acted {r.guard_acted}×{near}")
        if r.shape_refused:
            out.append(f"{r.agent_id}: {r.shape_refused} shape command(s) refused")
        if r.late_commands:
            out.append(
                f"{r.agent_id}: {r.late_commands} timed command(s) arrived late, applied on receipt"
            )
        if r.waiting_for_takeoff and r.alive is not False:
            out.append(
                f"{r.agent_id}: active but on the ground: no formation flight until `takeoff`"
            )
        out.extend(f"{r.agent_id}: {w}" for w in r.agent_warnings)
        return out
