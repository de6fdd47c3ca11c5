"""The agent side of the operator link: CommandState (rates, failsafe timer, mode commands,
simultaneous shape switches), pure and on injected times."""

from __future__ import annotations

import numpy as np
import pytest

from swarmform.config.operator import OperatorConfig
from swarmform.runtime.commands import CommandState
from swarmform.transport.messages import ModeCommand, ModeCommandName, RateCommand

CFG = OperatorConfig(hold_after_s=0.5, operator_lost_after_s=5.0, failsafe="land", shape_lead_s=1.0)
WALL_S = 1_700_000_000.0
"""The agents' wall clock in these tests (seconds since the epoch)."""


def state(
    config: OperatorConfig = CFG, initial_shape: str | None = None, wall_s: float = WALL_S
) -> CommandState:
    return CommandState(config, initial_shape, wall_time_s=lambda: wall_s, seq_margin_s=60.0)


def rate(seq: int, sent_s: float, t_y: float = 1.0, deadman: bool = True) -> RateCommand:
    return RateCommand(
        sender_id="operator",
        seq=seq,
        sent_time_s=sent_s,
        eta_rate=(0.0, 0.0, 0.0, 0.0, t_y),
        deadman=deadman,
    )


def mode(
    seq: int,
    sent_s: float,
    command: ModeCommandName = "hold",
    shape: str | None = None,
    effective_s: float | None = None,
) -> ModeCommand:
    return ModeCommand(
        sender_id="operator",
        seq=seq,
        sent_time_s=sent_s,
        command=command,
        shape=shape,
        effective_time_s=effective_s,
    )


def test_rate_applied_then_held_at_zero_after_hold_after_s() -> None:
    st = state()
    np.testing.assert_array_equal(st.current_rate(0.0), np.zeros(5))
    assert st.on_rate(rate(1, 100.0), 10.0)
    assert st.current_rate(10.0)[4] == 1.0
    assert st.current_rate(10.5)[4] == 1.0
    np.testing.assert_array_equal(st.current_rate(10.51), np.zeros(5))


def test_deadman_released_means_zero() -> None:
    st = state()
    st.on_rate(rate(1, 0.0, deadman=False), 0.0)
    np.testing.assert_array_equal(st.current_rate(0.0), np.zeros(5))


def test_reordered_rate_dropped_but_restart_accepted_after_hold() -> None:
    st = state()
    st.on_rate(rate(10, 0.0, t_y=1.0), 0.0)
    assert not st.on_rate(rate(9, 0.0, t_y=-1.0), 0.05)
    assert st.current_rate(0.05)[4] == 1.0
    assert st.on_rate(rate(0, 5.0, t_y=0.5), 0.6)  # new console, counter restarted
    assert st.current_rate(0.6)[4] == 0.5


def test_failsafe_after_operator_lost() -> None:
    st = state()
    assert st.failsafe_due(100.0) == "none"  # never contacted
    st.on_rate(rate(1, 0.0), 0.0)
    assert st.failsafe_due(5.0) == "none"
    assert st.failsafe_due(5.01) == "land"
    st.on_mode(mode(1, 5.0), 6.0)  # any operator message counts as contact
    assert st.failsafe_due(6.0) == "none"
    hold = state(CFG.model_copy(update={"failsafe": "hold"}))
    hold.on_rate(rate(1, 0.0), 0.0)
    assert hold.failsafe_due(5.5) == "hold"


def test_mode_dedup_ack_and_due_order() -> None:
    st = state()
    assert st.last_mode_seq is None
    assert st.on_mode(mode(5, 0.0, "takeoff"), 0.0)
    st.on_rate(rate(1, 0.4), 0.4)  # the console streams rates: the link is not silent
    assert not st.on_mode(mode(5, 0.8, "takeoff"), 0.8)  # retry
    assert not st.on_mode(mode(4, 0.8, "land"), 0.8)  # out of order
    assert st.refused == {"operator_out_of_order": 1} and st.duplicate_modes == 1
    assert st.on_mode(mode(6, 1.0, "activate"), 1.0)
    assert st.last_mode_seq == 6
    assert st.acked_seqs == (5, 6)  # exactly what was accepted: 4 is not acknowledged
    assert [m.command for m in st.due_commands(1.0)] == ["takeoff", "activate"]
    assert st.due_commands(1.0) == []
    assert st.on_mode(mode(3, 1.2, "estop"), 1.2)  # estop is never refused
    assert [m.command for m in st.due_commands(1.2)] == ["estop"]
    assert st.last_mode_seq == 6 and st.acked_seqs == (5, 6, 3)


def test_a_seq_beyond_the_wall_clock_is_refused_and_cannot_lock_the_operator_out() -> None:
    """Issue 9 item 6: one command with seq 1e14 made every later real one a duplicate."""
    st = state()
    base = int(WALL_S * 1000)  # a console started now counts from here
    assert not st.on_mode(mode(10**14, 0.0, "hold"), 0.0)
    assert not st.on_rate(rate(10**14, 0.0), 0.0)
    assert st.refused == {"operator_future_seq": 2}
    assert st.last_mode_seq is None and st.acked_seqs == ()
    assert st.failsafe_due(10.0) == "none"  # a refused message is no operator contact
    assert st.on_mode(mode(base + 1, 0.0, "land"), 0.1)  # the real land gets through
    assert st.acked_seqs == (base + 1,)
    assert [m.command for m in st.due_commands(0.1)] == ["land"]
    # Within the margin (clocks of two hosts differ) a seq is plausible …
    assert st.on_mode(mode(base + 59_000, 0.2, "hold"), 0.2)
    # … and an estop is taken even beyond it, without moving the counter.
    assert st.on_mode(mode(10**15, 0.3, "estop"), 0.3)
    assert st.last_mode_seq == base + 59_000


def test_a_console_whose_clock_went_back_is_heard_after_a_silence() -> None:
    st = state()
    assert st.on_mode(mode(5000, 0.0, "activate"), 0.0)
    assert st.on_mode(mode(4000, 0.0, "hold"), 2.0)  # silent for 2 s > hold_after_s
    assert st.last_mode_seq == 4000


def _feed_rates(st: CommandState, op_to_local_s: float, delays_s: list[float]) -> None:
    """Rates sent at operator times 0, 0.05, ... arriving with the given one-way delays."""
    for k, d in enumerate(delays_s):
        sent = 0.05 * k
        st.on_rate(rate(k, sent), sent + op_to_local_s + d)


def test_shape_change_is_simultaneous_across_agents() -> None:
    """Two agents with different clocks and delays receive the shape command at different
    times, yet switch at the same operator-clock instant (up to their min-delay difference)."""
    base_delay = [0.002, 0.030, 0.004, 0.060, 0.002]
    a = state()
    b = state()
    off_a, off_b = 1000.0, -37.0  # local clock − operator clock
    _feed_rates(a, off_a, base_delay)
    _feed_rates(b, off_b, [d + 0.001 for d in base_delay])
    cmd = mode(100, 0.3, "shape", "line", effective_s=1.3)
    a.on_mode(cmd, 0.3 + off_a + 0.010)  # A gets it after 10 ms
    b.on_mode(cmd, 0.3 + off_b + 0.400)  # B after 400 ms (retry, congestion)
    pa, pb = a.pending_shape(0.35 + off_a), b.pending_shape(0.75 + off_b)
    assert pa is not None and pb is not None
    assert pa[0] == pb[0] == "line"
    switch_a_op, switch_b_op = pa[1] - off_a, pb[1] - off_b
    assert abs(switch_a_op - switch_b_op) < 0.002
    assert switch_a_op == pytest.approx(1.3, abs=0.005)
    assert a.shape(pa[1] - 1e-6) == "grid" and a.shape(pa[1]) == "line"
    assert b.shape(pb[1] - 1e-6) == "grid" and b.shape(pb[1]) == "line"
    assert a.late_commands == b.late_commands == 0


def test_one_message_stamped_ahead_does_not_make_the_next_shape_command_late() -> None:
    """The clock offset is a minimum over 10 s: one rate stamped 5 s ahead of the operator's
    clock (recv - sent 5 s too low) used to pull it down, so a shape command right after was
    "late" (5 s in the past on the agent's clock) and switched on receipt, not with the
    others. Two such messages are left out of the minimum; a third moves it."""
    st = state()
    off_s = 100.0
    _feed_rates(st, off_s, [0.002] * 20)  # operator times 0 .. 0.95
    st.on_rate(rate(20, 1.0 + 5.0), 1.0 + off_s + 0.002)  # its send time 5 s ahead
    assert st.operator_offset_s == pytest.approx(off_s + 0.002)
    assert st.on_mode(mode(21, 1.05, "shape", "line", effective_s=2.05), 1.05 + off_s + 0.002)
    assert st.late_commands == 0
    assert st.pending_shape(1.1 + off_s) == ("line", pytest.approx(2.05 + off_s + 0.002))
    st.on_rate(rate(22, 1.1 + 5.0), 1.1 + off_s + 0.002)
    st.on_rate(rate(23, 1.15 + 5.0), 1.15 + off_s + 0.002)
    assert st.operator_offset_s == pytest.approx(off_s + 0.002 - 5.0)  # three: followed


def test_late_shape_command_applied_on_receipt_and_counted() -> None:
    st = state()
    st.on_rate(rate(0, 0.0), 0.0)
    st.on_mode(mode(1, 0.1, "shape", "circle", effective_s=1.1), 2.0)
    assert st.late_commands == 1
    assert st.shape(2.0) == "circle"
    assert [m.shape for m in st.due_commands(2.0)] == ["circle"]


def test_highest_seq_in_force_wins_regardless_of_arrival() -> None:
    st = state(initial_shape="line")
    assert st.shape(0.0) == "line"
    st.on_rate(rate(0, 0.0), 0.0)
    st.on_mode(mode(2, 0.0, "shape", "circle", effective_s=1.0), 0.0)
    st.on_mode(mode(3, 0.0, "shape", "triangle", effective_s=2.0), 0.0)
    assert st.pending_shape(0.5) == ("circle", 1.0)
    assert st.shape(1.5) == "circle"
    assert st.pending_shape(1.5) == ("triangle", 2.0)
    assert st.shape(2.0) == "triangle"
    assert st.pending_shape(2.0) is None


def test_a_command_to_take_effect_beyond_the_longest_lead_is_refused_and_counted() -> None:
    """No console stamps an effective time more than MAX_SHAPE_LEAD_S after sending: such a
    command would be acknowledged and then wait, for hours or for ever, to switch the shape."""
    st = state()
    st.on_rate(rate(0, 0.0), 0.0)
    assert not st.on_mode(mode(1, 0.1, "shape", "circle", effective_s=0.1 + 30.001), 0.1)
    assert st.refused == {"operator_far_effective_time": 1}
    assert 1 not in st.acked_seqs and st.pending_shape(0.2) is None
    assert st.on_mode(mode(2, 0.2, "shape", "line", effective_s=0.2 + 30.0), 0.2)
    assert st.on_mode(mode(3, 12.0, "shape", "circle", effective_s=1.1), 12.0)  # a late retry
    assert st.late_commands == 1
    sent_s = 2024.8162736485217  # a clock time where (t + 30) - t rounds above 30
    assert (sent_s + 30.0) - sent_s > 30.0
    assert st.on_mode(mode(4, sent_s, "shape", "grid", effective_s=sent_s + 30.0), 12.0)
