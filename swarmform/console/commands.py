"""The operator side of the operator link, as pure classes on an injected clock.

`RateSender` numbers the rate stream, `ModeSender` numbers mode commands and republishes them
until every live agent acknowledges that exact seq (`Telemetry.mode_seqs_acked`: an agent
that refused a command, or saw a higher seq, has not acknowledged it), and
`ShapeCycle` walks the shape list. The agent side, `CommandState`, is
`swarmform.runtime.commands` (it is part of the agent node); how shape commands are timed so
every agent switches together is explained there.

Sequence numbers: the console starts both counters at a base derived from the
wall clock in milliseconds (`session_seq_base`), so a restarted console's
numbers are higher than anything the previous session used (it publishes far
fewer than 1000 messages per second); agents can then drop every seq ≤ the last
seen without knowing about sessions.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from swarmform.config.models import SwarmformConfig
from swarmform.config.operator import OperatorConfig
from swarmform.core import make_shape
from swarmform.core.morph import assign_slots, assigned
from swarmform.transport.messages import ModeCommand, ModeCommandName, RateCommand

FloatArray = NDArray[np.float64]


def session_seq_base(wall_time_s: float) -> int:
    """First sequence number of a console session (milliseconds of wall time)."""
    return int(wall_time_s * 1000.0)


def short_seq(seq: int) -> str:
    """Display form of a seq: session bases are wall-clock ms, so only the tail is useful."""
    return f"#…{seq % 10000:04d}" if seq >= 10000 else f"#{seq}"


class RateSender:
    """Numbers the RateCommand stream (best effort: a lost sample is replaced 1/rate_hz later)."""

    def __init__(self, sender_id: str, first_seq: int) -> None:
        self._sender_id = sender_id
        self._seq = first_seq

    def make(self, eta_rate: FloatArray, deadman: bool, now_s: float) -> RateCommand:
        r = [float(x) for x in eta_rate]
        msg = RateCommand(
            sender_id=self._sender_id,
            seq=self._seq,
            sent_time_s=now_s,
            eta_rate=(r[0], r[1], r[2], r[3], r[4]),
            deadman=deadman,
        )
        self._seq += 1
        return msg


@dataclass
class _Outstanding:
    msg: ModeCommand
    first_sent_s: float
    last_sent_s: float
    gave_up: bool = False


class ModeSender:
    """Numbers mode commands and republishes them until every live agent acked them.

    Zenoh's reliable channel already retransmits on a link, but not across a
    session that was down or an agent that was restarting; republishing the same
    seq is harmless because agents de-duplicate, and the ack is end to end
    (the agent's own telemetry), so the operator *sees* who has the command.
    """

    def __init__(self, sender_id: str, first_seq: int, config: OperatorConfig) -> None:
        self._sender_id = sender_id
        self._seq = first_seq
        self._cfg = config
        self._acked: dict[str, set[int]] = {}
        self._outstanding: list[_Outstanding] = []
        self.last_issued: ModeCommand | None = None

    def issue(
        self,
        command: ModeCommandName,
        now_s: float,
        shape: str | None = None,
        assignment: Sequence[int] | None = None,
    ) -> ModeCommand:
        """Number a new command; a shape command carries its slot assignment (`SlotPlanner`)
        and takes effect `shape_lead_s` from now, on every agent at once."""
        effective_s = now_s + self._cfg.shape_lead_s if command == "shape" else None
        msg = ModeCommand(
            sender_id=self._sender_id,
            seq=self._seq,
            sent_time_s=now_s,
            command=command,
            shape=shape,
            effective_time_s=effective_s,
            assignment=None if assignment is None else tuple(int(a) for a in assignment),
        )
        self._seq += 1
        self._outstanding.append(_Outstanding(msg, now_s, now_s))
        self.last_issued = msg
        return msg

    def on_ack(self, agent_id: str, acked_seqs: Iterable[int]) -> None:
        """Record the seqs an agent acknowledged (only those of commands still outstanding
        are kept: the agent repeats its newest ones in every telemetry)."""
        outstanding = {o.msg.seq for o in self._outstanding}
        seen = self._acked.setdefault(agent_id, set())
        seen.update(seq for seq in acked_seqs if seq in outstanding)
        seen.intersection_update(outstanding)

    def acked_by(self, agent_id: str) -> frozenset[int]:
        """The outstanding seqs `agent_id` has acknowledged."""
        return frozenset(self._acked.get(agent_id, ()))

    def missing_acks(self, seq: int, agents: list[str]) -> list[str]:
        return [a for a in agents if seq not in self._acked.get(a, ())]

    def retries_due(self, now_s: float, live_agents: list[str]) -> list[ModeCommand]:
        """Commands to republish now (unacked by some live agent, retry period elapsed)."""
        out: list[ModeCommand] = []
        keep: list[_Outstanding] = []
        for o in self._outstanding:
            missing = self.missing_acks(o.msg.seq, live_agents)
            if live_agents and not missing:
                continue  # fully acknowledged
            if now_s - o.first_sent_s > self._cfg.mode_give_up_s:
                o.gave_up = True
                keep.append(o)
                continue
            if now_s - o.last_sent_s >= self._cfg.mode_retry_s:
                # Same seq; fresh sent_time_s keeps the agents' clock-offset estimate honest.
                out.append(
                    ModeCommand(
                        sender_id=o.msg.sender_id,
                        seq=o.msg.seq,
                        sent_time_s=now_s,
                        command=o.msg.command,
                        shape=o.msg.shape,
                        effective_time_s=o.msg.effective_time_s,
                        assignment=o.msg.assignment,
                    )
                )
                o.last_sent_s = now_s
            keep.append(o)
        self._outstanding = keep
        return out

    def retrying(self, live_agents: list[str], now_s: float) -> bool:
        """Some live agent has not acknowledged a command the console still retries."""
        return any(
            self.missing_acks(o.msg.seq, live_agents)
            and now_s - o.first_sent_s <= self._cfg.mode_give_up_s
            for o in self._outstanding
        )

    def warnings(self, live_agents: list[str], now_s: float) -> list[str]:
        """One line per command some live agent has not acknowledged after its first retry
        (`mode_retry_s`); after `mode_give_up_s` the line says the console stopped retrying."""
        out: list[str] = []
        for o in self._outstanding:
            missing = self.missing_acks(o.msg.seq, live_agents)
            if not missing or now_s - o.first_sent_s < self._cfg.mode_retry_s:
                continue
            state = "gave up" if o.gave_up else f"retrying, {now_s - o.first_sent_s:.0f} s"
            out.append(
                f"mode {short_seq(o.msg.seq)} {o.msg.command} not acked by "
                f"{', '.join(missing)} ({state})"
            )
        return out

    def unacked(self, live_agents: list[str]) -> list[tuple[ModeCommand, list[str]]]:
        return [
            (o.msg, self.missing_acks(o.msg.seq, live_agents))
            for o in self._outstanding
            if self.missing_acks(o.msg.seq, live_agents)
        ]


class ShapeCycle:
    """The operator's target shape and the next/previous walk through config.shapes."""

    def __init__(self, shapes: tuple[str, ...], start: str) -> None:
        self._shapes = shapes
        self._k = shapes.index(start)

    @property
    def current(self) -> str:
        return self._shapes[self._k]

    def step(self, delta: int) -> str:
        self._k = (self._k + delta) % len(self._shapes)
        return self.current

    def set(self, shape: str) -> str:
        if shape not in self._shapes:
            raise ValueError(f"unknown shape {shape!r}; configured: {list(self._shapes)}")
        self._k = self._shapes.index(shape)
        return self.current


class SlotPlanner:
    """Which slot of the shape in force each drone holds, and the slot assignment of the next
    shape: the minimum-sum-of-squared-distances assignment from the current slots to the new
    shape's (`core.morph.assign_slots`, CAPT), computed once here and sent with the command
    so that every agent applies the same permutation."""

    def __init__(self, n: int, spacing_m: float, base_m: NDArray[np.float64]) -> None:
        self.n = n
        self.spacing_m = spacing_m
        self.base_m = np.array(base_m, dtype=np.float64, copy=True)
        self.scale: tuple[float, float] = (1.0, 1.0)

    @staticmethod
    def from_config(config: SwarmformConfig) -> SlotPlanner:
        planner = SlotPlanner(
            len(config.swarm.agents), config.swarm.spacing_m, config.base_configuration()
        )
        eta = config.swarm.initial_eta
        planner.scale = (float(eta[1]), float(eta[2]))
        return planner

    def load_solver(self) -> None:
        """Load the assignment solver now (scipy.optimize: 0.3 s on an idle machine, over a
        second on a loaded one) rather than in the first shape command, where it is taken from
        the command's `shape_lead_s`. A live console calls it at start; a simulation on a
        manual clock need not (planning takes none of its time)."""
        assign_slots(self.base_m, self.base_m)

    def assignment(self, shape: str, scale: tuple[float, float] | None = None) -> tuple[int, ...]:
        """Slot assignment for a switch to ``shape`` at the formation scale ``scale`` (the
        swarm's consensus; the last known, or the configured one, when None)."""
        if scale is not None and all(np.isfinite(scale)) and min(abs(scale[0]), abs(scale[1])) > 0:
            self.scale = (abs(float(scale[0])), abs(float(scale[1])))
        goal = make_shape(shape, self.n, self.spacing_m)  # type: ignore[arg-type]
        return assign_slots(self.base_m, goal, self.scale)

    def commit(self, shape: str, assignment: Sequence[int]) -> None:
        """The command was issued: the drones will hold ``shape``'s slots in this order."""
        goal = make_shape(shape, self.n, self.spacing_m)  # type: ignore[arg-type]
        self.base_m = assigned(goal, assignment)
