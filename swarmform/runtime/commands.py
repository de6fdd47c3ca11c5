"""The agent side of the operator link: `CommandState`, pure, on an injected clock.

`CommandState` digests RateCommand / ModeCommand messages and answers "what rate do I apply
now", "is the operator lost", "which shape is in force". The operator side (numbering,
republishing until acknowledged) is `swarmform.console.commands`.

Shape changes must switch every agent at the same instant, otherwise agents
run consensus (ALGORITHM step 2) and the pair constraints (step 3) over different
base configurations for a while. The console therefore stamps a shape command
with `effective_time_s` = its own clock + `shape_lead_s`, and each agent maps the
operator clock onto its own with an offset estimated from every operator
message: offset ≈ min over a recent window of (receive_time − sent_time),
which is the clock offset plus the *minimum* one-way delay, so jitter and
queuing do not move it. The minimum is taken after dropping the `OFFSET_OUTLIERS` lowest
samples: one message stamped ahead of the operator's clock (a console's clock stepped, a
corrupted send time) would otherwise pull the offset down for a whole window and make every
shape command of it "late", applied on receipt at a different instant on each agent.
Agents that received the command at different times, even with different local clocks,
thus switch within the spread of their minimum delays (sub-millisecond on a LAN). A command
that arrives after its effective time is applied on receipt and counted in `late_commands`
(in telemetry, and on the console).
Among shape commands already in force the highest sequence number wins, so the
outcome does not depend on the order in which duplicates or retries arrive.

Sequence numbers: consoles start their counters at a wall-clock base in milliseconds
(`console.commands.session_seq_base`), so a restarted console's numbers are higher than
anything the previous session used; agents can then drop every seq below the last accepted
without knowing about sessions. That makes one seq far in the future a lock-out (issue 9
item 6: a command with seq 1e14 turned every later real command into a "duplicate"), so:

- a seq beyond the agent's wall clock in milliseconds plus `runtime.operator_seq_margin_s` (for
  clock differences between hosts) cannot come from a console and is refused, counted in
  `refused["operator_future_seq"]` (estop excepted: stopping is never refused, but it does not
  move the counter either);
- a command to take effect more than `MAX_SHAPE_LEAD_S` after its own send time is refused,
  counted in `refused["operator_far_effective_time"]`: no console issues one, and accepted it
  would be acknowledged and then wait, for hours or for ever, to switch the shape;
- an agent acknowledges exactly the seqs it accepted (`acked_seqs`, the newest
  `MAX_ACKED_SEQS`), not "the highest seen", so a console never takes a refused or superseded
  command for an acknowledged one; a retry of an accepted seq is a duplicate (acknowledged
  again, not applied again); an unseen seq below the last accepted is refused as out of order
  (counted) unless the operator link was silent for `hold_after_s` (a console restarted with a
  wall clock that went back).

The wall clock is injected (`wall_time_s`, seconds since the epoch), never read here.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from swarmform.config.operator import MAX_SHAPE_LEAD_S, OperatorConfig
from swarmform.transport.messages import MAX_ACKED_SEQS, ModeCommand, RateCommand

FloatArray = NDArray[np.float64]
Failsafe = Literal["none", "hold", "land"]
MAX_LEAD_CHECK_S = MAX_SHAPE_LEAD_S + 1e-6
"""The longest lead plus the rounding of ``(t + lead) - t`` on a clock of days (~1e-10 s)."""
OFFSET_WINDOW_S = 10.0
"""How much history the clock-offset minimum uses: long enough to contain a
minimum-delay sample at 20 Hz, short enough to follow clock drift (≈1e-5)."""
OFFSET_OUTLIERS = 2
"""The lowest offset samples of the window left out of the minimum (module doc; fewer while
the window holds fewer than twice as many and one): at 20 Hz a window holds ~200, so the
estimate is the third-lowest delay, within tens of µs of the lowest on a LAN, and a console
whose offset legitimately dropped is followed after 3 messages."""


@dataclass(frozen=True)
class PendingCommand:
    """A mode command accepted by an agent, with its local application time."""

    command: ModeCommand
    apply_at_local_s: float
    late: bool


class CommandState:
    """Agent-side receiver of the operator link (pure; feed it messages and the time).

    Wire-in: call `on_rate` / `on_mode` from the bus callbacks (guard with the
    agent's lock, this class is not thread-safe), then once per control tick read
    `current_rate(now_s)` into `StepInput.eta_rate_cmd`, apply `due_commands(now_s)`,
    use `shape(now_s)` for the base configuration, act on `failsafe_due(now_s)`,
    and publish `acked_seqs` as `Telemetry.mode_seqs_acked` (`last_mode_seq` as
    `Telemetry.last_mode_seq_acked`).
    """

    def __init__(
        self,
        config: OperatorConfig,
        initial_shape: str | None = None,
        offset_window_s: float = OFFSET_WINDOW_S,
        *,
        wall_time_s: Callable[[], float],
        seq_margin_s: float = 60.0,
    ) -> None:
        self._cfg = config
        self._wall_time_s = wall_time_s
        self._seq_margin_s = seq_margin_s
        self._acked: deque[int] = deque(maxlen=MAX_ACKED_SEQS)
        self.refused: dict[str, int] = {}
        """Operator messages refused, by reason (`operator_future_seq`, `operator_out_of_order`)."""
        self._initial_shape = initial_shape if initial_shape is not None else config.start_shape
        self._window_s = offset_window_s
        self._offset_samples: deque[tuple[float, float]] = deque()
        self._rate: RateCommand | None = None
        self._rate_recv_s = float("-inf")
        self._last_contact_s: float | None = None
        self._last_mode_seq: int | None = None
        self._pending: list[PendingCommand] = []
        self._shape_cmds: list[PendingCommand] = []
        self.late_commands = 0
        self.rejected_rates = 0
        self.duplicate_modes = 0

    # ---------------------------------------------------------------- ingestion
    def _sample_offset(self, sent_time_s: float, now_s: float) -> None:
        self._offset_samples.append((now_s, now_s - sent_time_s))
        while self._offset_samples and self._offset_samples[0][0] < now_s - self._window_s:
            self._offset_samples.popleft()

    @property
    def operator_offset_s(self) -> float | None:
        """Estimated local − operator clock (includes the minimum one-way delay)."""
        if not self._offset_samples:
            return None
        dropped = min(OFFSET_OUTLIERS, (len(self._offset_samples) - 1) // 2)  # under half
        lowest = heapq.nsmallest(dropped + 1, (off for _t, off in self._offset_samples))
        return lowest[-1]

    def _beyond_clock(self, seq: int) -> bool:
        """A seq no console could have counted to yet (module doc)."""
        return seq > (self._wall_time_s() + self._seq_margin_s) * 1000.0

    def _refuse(self, reason: str) -> bool:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        return False

    def on_rate(self, msg: RateCommand, now_s: float) -> bool:
        """Accept a rate sample unless it is older than the one in hand (reordering) or its seq
        is beyond the clock (module doc).

        After `hold_after_s` of silence any (plausible) seq is accepted, so a console whose
        counter went backwards cannot lock the agent out.
        """
        if self._beyond_clock(msg.seq):
            return self._refuse("operator_future_seq")
        self._last_contact_s = now_s
        self._sample_offset(msg.sent_time_s, now_s)
        fresh = now_s - self._rate_recv_s <= self._cfg.hold_after_s
        if self._rate is not None and fresh and msg.seq <= self._rate.seq:
            self.rejected_rates += 1
            return False
        self._rate = msg
        self._rate_recv_s = now_s
        return True

    def on_mode(self, msg: ModeCommand, now_s: float) -> bool:
        """Accept a mode command once (retries carry the same seq); True if it was new.

        estop is accepted whatever its seq (stopping must never be refused); the rest of the
        rules are in the module doc.
        """
        estop = msg.command == "estop"
        beyond = self._beyond_clock(msg.seq)
        if beyond and not estop:
            return self._refuse("operator_future_seq")
        effective_s = msg.effective_time_s
        if effective_s is not None and effective_s - msg.sent_time_s > MAX_LEAD_CHECK_S:
            return self._refuse("operator_far_effective_time")
        silent = (
            self._last_contact_s is None or now_s - self._last_contact_s > self._cfg.hold_after_s
        )
        self._last_contact_s = now_s
        self._sample_offset(msg.sent_time_s, now_s)
        if msg.seq in self._acked:
            self.duplicate_modes += 1
            return False
        last = self._last_mode_seq
        if last is not None and msg.seq < last and not estop and not silent:
            return self._refuse("operator_out_of_order")
        self._acked.append(msg.seq)
        if not beyond:
            self._last_mode_seq = msg.seq if last is None or silent else max(last, msg.seq)
        apply_at_s = now_s
        late = False
        if msg.effective_time_s is not None:
            offset_s = self.operator_offset_s
            assert offset_s is not None  # just sampled
            wanted_s = msg.effective_time_s + offset_s
            late = wanted_s < now_s
            apply_at_s = max(wanted_s, now_s)
        if late:
            self.late_commands += 1
        pending = PendingCommand(msg, apply_at_s, late)
        self._pending.append(pending)
        if msg.command == "shape" and msg.shape is not None:
            self._shape_cmds.append(pending)
        return True

    # ---------------------------------------------------------------- queries
    @property
    def last_mode_seq(self) -> int | None:
        """Newest ModeCommand seq accepted: what Telemetry.last_mode_seq_acked reports."""
        return self._last_mode_seq

    @property
    def acked_seqs(self) -> tuple[int, ...]:
        """The exact seqs of the newest accepted mode commands (Telemetry.mode_seqs_acked)."""
        return tuple(self._acked)

    @property
    def last_rate(self) -> RateCommand | None:
        return self._rate

    def rate_age_s(self, now_s: float) -> float:
        return now_s - self._rate_recv_s

    def current_rate(self, now_s: float) -> FloatArray:
        """(5,) η̇ to apply now: zero if none, stale (> hold_after_s), or deadman released."""
        if self._rate is None or not self._rate.deadman:
            return np.zeros(5)
        if now_s - self._rate_recv_s > self._cfg.hold_after_s:
            return np.zeros(5)
        return np.array(self._rate.eta_rate, dtype=np.float64)

    def failsafe_due(self, now_s: float) -> Failsafe:
        """The configured failsafe once no operator message arrived for operator_lost_after_s.

        "none" before the first contact: without a console the agent never got a
        takeoff, and a rate, so there is nothing to fail safe from. Returns "none"
        again as soon as messages resume; latching is the agent's decision.
        """
        if self._last_contact_s is None:
            return "none"
        if now_s - self._last_contact_s > self._cfg.operator_lost_after_s:
            return self._cfg.failsafe
        return "none"

    def due_commands(self, now_s: float) -> list[ModeCommand]:
        """Commands whose application time has come, each returned exactly once, in seq order."""
        due = [p for p in self._pending if p.apply_at_local_s <= now_s]
        self._pending = [p for p in self._pending if p.apply_at_local_s > now_s]
        return [p.command for p in sorted(due, key=lambda p: p.command.seq)]

    def shape(self, now_s: float) -> str:
        """Shape in force: the highest-seq shape command whose time has come."""
        in_force = [p for p in self._shape_cmds if p.apply_at_local_s <= now_s]
        if not in_force:
            return self._initial_shape
        best = max(in_force, key=lambda p: p.command.seq)
        assert best.command.shape is not None
        return best.command.shape

    def shape_command(self, now_s: float) -> ModeCommand | None:
        """The shape command in force (highest seq whose time has come; None: the initial
        shape), for its slot assignment."""
        in_force = [p for p in self._shape_cmds if p.apply_at_local_s <= now_s]
        if not in_force:
            return None
        return max(in_force, key=lambda p: p.command.seq).command

    def pending_shape(self, now_s: float) -> tuple[str, float] | None:
        """(shape, local time it takes effect) of the next scheduled shape change, if any."""
        current = self.shape(now_s)
        applied_seq = max(
            (p.command.seq for p in self._shape_cmds if p.apply_at_local_s <= now_s), default=-1
        )
        future = [
            p
            for p in self._shape_cmds
            if p.apply_at_local_s > now_s and p.command.seq > applied_seq
        ]
        if not future:
            return None
        nxt = min(future, key=lambda p: p.apply_at_local_s)
        assert nxt.command.shape is not None
        if nxt.command.shape == current and len(future) == 1:
            return None
        return nxt.command.shape, nxt.apply_at_local_s
