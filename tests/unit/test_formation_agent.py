"""FormationAgent: neighbour ageing rules around core.step (no I/O, injected time)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from swarmform.config import load_config_text
from swarmform.runtime.formation_agent import FormationAgent
from tests.builders import swarm_toml

CONFIG = swarm_toml("t", "abcd", extra="[runtime]\nstale_after_s = 0.5\nlost_after_s = 5.0\n")

SIGMA2 = 0.01 * np.eye(2)


def _agent() -> FormationAgent:
    return FormationAgent(load_config_text(CONFIG), "a")


def _feed(agent: FormationAgent, agent_id: str, eta: list[float], t_s: float, seq: int) -> None:
    agent.on_neighbour_state(
        agent_id, np.array(eta), SIGMA2, np.zeros(2), True, seq, received_at_s=t_s
    )


def test_fresh_neighbours_pull_the_copy_towards_them() -> None:
    agent = _agent()
    for k, other in enumerate(("b", "c", "d")):
        _feed(agent, other, [0.0, 10.0, 10.0, 1.0, 0.0], 0.0, k + 1)
    out = agent.tick(0.1, SIGMA2, np.zeros(5), active=True)
    assert out.eta[3] > 0.0  # t_x moves toward the neighbours' 1.0
    assert not any(view.stale for view in out.neighbours.values())


def test_stale_neighbour_leaves_the_consensus_sum() -> None:
    agent = _agent()
    _feed(agent, "b", [0.0, 10.0, 10.0, 5.0, 0.0], 0.0, 1)
    _feed(agent, "c", [0.0, 10.0, 10.0, 0.0, 0.0], 0.9, 1)
    _feed(agent, "d", [0.0, 10.0, 10.0, 0.0, 0.0], 0.9, 1)
    out = agent.tick(1.0, SIGMA2, np.zeros(5), active=True)  # b is 1 s old > 0.5 s
    assert out.neighbours["b"].stale
    assert out.eta[3] == pytest.approx(0.0)


def test_stale_data_makes_the_constraint_stricter() -> None:
    # At s = 4.4 the adjacent pairs are just feasible with fresh Σ (bound ≈ 4.22 m);
    # a stale neighbour's inflated covariance pushes the scale up, never down.
    text = CONFIG.replace("[0.0, 10.0, 10.0, 0.0, 0.0]", "[0.0, 4.4, 4.4, 0.0, 0.0]")
    fresh = FormationAgent(load_config_text(text), "a")
    stale = FormationAgent(load_config_text(text), "a")
    for agent, t_b in ((fresh, 0.9), (stale, 0.0)):
        _feed(agent, "b", [0.0, 4.4, 4.4, 0.0, 0.0], t_b, 1)
        _feed(agent, "c", [0.0, 4.4, 4.4, 0.0, 0.0], 0.9, 1)
        _feed(agent, "d", [0.0, 4.4, 4.4, 0.0, 0.0], 0.9, 1)
    shrink = np.array([0.0, -1.0, -1.0, 0.0, 0.0])
    out_fresh = fresh.tick(1.0, SIGMA2, shrink, active=True)
    out_stale = stale.tick(1.0, SIGMA2, shrink, active=True)
    assert out_stale.neighbours["b"].stale and not out_fresh.neighbours["b"].stale
    assert out_stale.eta[1] > out_fresh.eta[1] or out_stale.eta[2] > out_fresh.eta[2]


def test_lost_neighbour_becomes_an_obstacle_not_a_constraint() -> None:
    agent = _agent()
    _feed(agent, "b", [0.0, 10.0, 10.0, 0.0, 0.0], 0.0, 1)
    agent.on_liveliness("b", False)
    out = agent.tick(0.2, SIGMA2, np.zeros(5), active=True)
    assert out.neighbours["b"].lost
    assert out.result is not None
    pairs = {tuple(p) for p in out.result.diagnostics.pair_index.tolist()}
    assert all(1 not in pair for pair in pairs)


def test_old_sequence_numbers_are_ignored() -> None:
    agent = _agent()
    _feed(agent, "b", [0.0, 10.0, 10.0, 1.0, 0.0], 0.0, 5)
    assert not agent.on_neighbour_state(
        "b", np.array([0.0, 10.0, 10.0, 9.0, 0.0]), SIGMA2, np.zeros(2), True, 4, 0.1
    )
    assert not agent.on_neighbour_state("zz", np.zeros(5), SIGMA2, np.zeros(2), True, 9, 0.1)


def test_inactive_agent_holds_its_copy() -> None:
    agent = _agent()
    out = agent.tick(0.1, SIGMA2, np.array([0.0, 0.0, 0.0, 1.0, 0.0]), active=False)
    assert out.result is None and not out.moved
    np.testing.assert_allclose(out.eta, [0.0, 10.0, 10.0, 0.0, 0.0])


def test_never_heard_neighbour_is_an_obstacle_at_its_start_not_a_growing_constraint() -> None:
    agent = _agent()
    for k, other in enumerate(("b", "c")):
        _feed(agent, other, [0.0, 10.0, 10.0, 0.0, 0.0], 29.9, k + 1)
    # d never spoke. Long after start, a grown Σ_d would force the scale up; it must not.
    out = agent.tick(30.0, SIGMA2, np.zeros(5), active=True)
    assert out.neighbours["d"].lost and not out.neighbours["d"].alive
    assert out.result is not None
    pairs = {tuple(p) for p in out.result.diagnostics.pair_index.tolist()}
    assert all(3 not in pair for pair in pairs)
    np.testing.assert_allclose(out.eta[1:3], [10.0, 10.0], atol=1e-9)


def test_command_history_integrates_the_change_since_a_copy() -> None:
    from swarmform.runtime.formation_agent import CommandHistory

    history = CommandHistory(span_s=2.0)
    for k in range(20):  # 1 m/s north for 1 s, then stop
        history.append(0.1 * k, np.array([0.0, 0.0, 0.0, 0.0, 1.0 if k < 10 else 0.0]))
    # A copy computed at 0.5 s under 1 m/s, extrapolated with 1 m/s to 1.5 s, overshoots by
    # the 0.5 s since the stop: the change integrates to −0.5 m.
    change = history.change(np.array([0.5, 1.2, 5.0]), 1.5)
    np.testing.assert_allclose(change[:, 4], [-0.5, 0.0, 0.0], atol=1e-12)


def test_a_stop_is_not_extrapolated_past_by_late_copies() -> None:
    """With 0.5 s of delay, a neighbour's copy sent just before the stop carries the old rate;
    the own command history corrects it, so consensus does not pull the copy on."""
    agent = _agent()
    go = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    for k in range(10):
        agent.tick(0.1 * k, SIGMA2, go, active=False)
    for k in range(10, 16):
        agent.tick(0.1 * k, SIGMA2, np.zeros(5), active=False)
    # Copies computed at 0.9 s (moving), seen at 1.5 s, with the feed-forward rate of 1 m/s.
    for n, other in enumerate(("b", "c", "d")):
        agent.on_neighbour_state(
            other,
            np.array([0.0, 10.0, 10.0, 0.0, 1.0]),
            SIGMA2,
            np.zeros(2),
            True,
            n + 1,
            received_at_s=1.5,
            sent_at_s=0.9,
            eta_rate=go,
        )
    # Computed at 0.9 s for 1.0 s, when every copy stopped: where every copy is at 1.5 s.
    agent.eta = np.array([0.0, 10.0, 10.0, 0.0, 1.0])
    out = agent.tick(1.5, SIGMA2, np.zeros(5), active=True)
    # Extrapolated with the old rate alone they would be at 1.5 and pull the copy to 1.2.
    assert out.eta[4] == pytest.approx(1.0, abs=1e-9)


def _state(
    agent: FormationAgent,
    eta: list[float],
    seq: int,
    received_s: float,
    sent_s: float | None = None,
    cov: np.ndarray = SIGMA2,
    other: str = "b",
) -> bool:
    return agent.on_neighbour_state(
        other, np.array(eta), cov, np.zeros(2), True, seq, received_s, sent_at_s=sent_s
    )


ETA = [0.0, 10.0, 10.0, 0.0, 0.0]


def test_repeated_reordered_and_replayed_states_are_counted_not_dropped_silently() -> None:
    agent = _agent()
    assert _state(agent, ETA, 10, 0.0, 0.0)
    assert not _state(agent, ETA, 10, 0.1, 0.0)  # the same state again
    assert not _state(agent, ETA, 9, 0.1, -0.1)  # reordered on the way
    assert _state(agent, ETA, 11, 0.2, 0.1)
    assert not _state(agent, ETA, 12, 0.3, 0.05)  # newer seq, older time: not its clock
    # Silent for longer than stale_after_s: a lower seq with a newer time is a restart …
    assert _state(agent, ETA, 1, 2.0, 2.0)
    # … and one with an older time an old message played back.
    assert not _state(agent, ETA, 0, 4.0, 1.5)
    assert agent.rejected == {
        "duplicate": 1,
        "out_of_order": 1,
        "clock_backwards": 1,
        "replayed": 1,
    }


def test_a_state_from_the_future_is_refused() -> None:
    agent = _agent()  # neighbour_age_from = "sent": the clocks are shared
    assert not _state(agent, ETA, 1, 0.0, 5.0)  # sent 5 s after "now"
    assert _state(agent, ETA, 2, 0.0, 0.3)  # within future_margin_s (jitter, offsets)
    # Without shared clocks only the sender's own pace is checkable: its time may not run
    # ahead of real time between its messages.
    text = CONFIG.replace(
        "stale_after_s = 0.5", 'stale_after_s = 0.5\nneighbour_age_from = "received"'
    )
    remote = FormationAgent(load_config_text(text), "a")
    assert _state(remote, ETA, 1, 100.0, 5000.0)  # any clock offset is fine …
    assert _state(remote, ETA, 2, 100.1, 5000.1)
    assert not _state(remote, ETA, 3, 100.2, 5003.0)  # … 2.7 s of its time in 0.1 s is not
    assert agent.rejected == {"future_time": 1} and remote.rejected == {"future_time": 1}


def test_scale_translation_and_jumps_beyond_the_senders_limits_are_refused() -> None:
    agent = _agent()
    assert not _state(agent, [0.0, -1.0, 10.0, 0.0, 0.0], 1, 0.0)
    assert not _state(agent, [0.0, 10.0, 10.0, 2e4, 0.0], 2, 0.0)
    assert _state(agent, ETA, 3, 0.0)
    # Its own slot (b: base (0.5, -0.5) × 10 from the centre) may move v_max·Δt = 0.2 m per
    # 0.1 s, with the margin: 1.5·0.2 + 0.05 = 0.35 m.
    assert _state(agent, [0.0, 10.0, 10.0, 0.3, 0.0], 4, 0.1)
    assert not _state(agent, [0.0, 10.0, 10.0, 0.7, 0.0], 5, 0.2)
    assert not _state(agent, [0.0, 3.0, 3.0, 0.3, 0.0], 6, 0.2)  # the scale 3
    # A sender's claimed time cannot stretch what it may move: 0.1 s of arrival, + margin.
    assert not _state(agent, [0.0, 10.0, 10.0, 3.0, 0.0], 7, 0.3, sent_s=10.0)
    assert agent.rejected == {
        "scale_range": 1,
        "translation_range": 1,
        "eta_jump": 2,
        "future_time": 1,
    }


def test_a_huge_covariance_makes_the_neighbour_an_obstacle_of_capped_size() -> None:
    """Issue 9 item 2: Σ = (1e12, 0, 1e12) is SPD, so the codec accepts it."""
    agent = _agent()
    for seq, other in enumerate(("c", "d")):
        _state(agent, ETA, seq + 1, 0.0, other=other)
    assert _state(agent, ETA, 1, 0.0, cov=np.diag([1e12, 1e12]))
    assert agent.rejected == {"sigma_cap": 1}
    previous = agent.reference()
    out = agent.tick(0.1, SIGMA2, np.array([0.0, 0.0, 0.0, 0.0, 1.0]), active=True)
    assert out.neighbours["b"].lost
    assert out.result is not None
    # The obstacle is ξ·max_sigma_m = 2.97·0.5 m wide, not 3e6 m: the step is the command's.
    moved_m = float(np.hypot(*(out.reference_m - previous)))
    assert moved_m == pytest.approx(0.1, abs=0.01)


def test_a_covariance_at_the_float_limit_is_capped_not_zeroed() -> None:
    """(1e308, 0, 1e308) is codec-valid (finite, SPD) but its λ_max overflows: scaling it by
    cap / λ_max made Σ = 0, an obstacle with no uncertainty at all. It is the obstacle of
    capped size a Σ of 1e12 makes."""
    outputs = []
    for variance_m2 in (1e12, 1e308):
        agent = _agent()
        for seq, other in enumerate(("c", "d")):
            _state(agent, ETA, seq + 1, 0.0, other=other)
        assert _state(agent, ETA, 1, 0.0, cov=np.diag([variance_m2, variance_m2]))
        assert agent.rejected == {"sigma_cap": 1}
        out = agent.tick(0.1, SIGMA2, np.array([0.0, 0.0, 0.0, 0.0, 1.0]), active=True)
        assert out.result is not None
        outputs.append((out.reference_m, out.result.diagnostics.obstacle_clearance_m))
    (ref_12, clearance_12), (ref_308, clearance_308) = outputs
    assert clearance_308 == clearance_12
    np.testing.assert_array_equal(ref_308, ref_12)


def test_late_but_flowing_data_stay_in_consensus_stale_data_do_not() -> None:
    agent = _agent()
    # b's states arrive every 0.1 s, each 0.8 s old: a slow link, not a silent neighbour.
    for k in range(12):
        t_s = 0.1 * k
        _state(agent, [0.0, 10.0, 10.0, 1.0, 0.0], k + 1, t_s, sent_s=t_s - 0.8)
    out = agent.tick(1.15, SIGMA2, np.zeros(5), active=True)
    view = out.neighbours["b"]
    assert view.late and not view.stale and not view.lost
    assert out.eta[3] > 0.0  # its t_x = 1 still pulls
    # The same data under the rule before issue 9: older than stale_after_s, so stale.
    text = CONFIG + 'late_inflation = "reachable"\n'
    before = FormationAgent(load_config_text(text), "a")
    for k in range(12):
        t_s = 0.1 * k
        _state(before, [0.0, 10.0, 10.0, 1.0, 0.0], k + 1, t_s, sent_s=t_s - 0.8)
    old = before.tick(1.15, SIGMA2, np.zeros(5), active=True)
    assert old.neighbours["b"].stale and old.eta[3] == pytest.approx(0.0)


def test_command_history_answers_one_time_as_it_answers_many() -> None:
    """`change` for many start times (arrays) and `change_one` (floats) are the same
    arithmetic: bit-identical, also for times before and after the history."""
    from swarmform.runtime.formation_agent import SMALL_QUERIES, CommandHistory

    rng = np.random.default_rng(7)
    history = CommandHistory(span_s=1.5)
    for k in range(40):
        history.append(0.1 * k + rng.uniform(0.0, 0.01), rng.normal(size=5))
    starts = np.concatenate([rng.uniform(1.0, 4.5, size=2 * SMALL_QUERIES), [-1.0, 9.0, 3.9]])
    many = history.change(starts, 3.95)
    one_by_one = np.array([history.change_one(float(t), 3.95) for t in starts])
    assert many.shape == (starts.shape[0], 5)
    assert np.array_equal(many, one_by_one)
    assert np.array_equal(history.change(starts[:3], 3.95), one_by_one[:3])


_WILD = st.floats(-1e6, 1e6, allow_nan=False)
_MESSAGE = st.fixed_dictionaries(
    {
        "sender": st.sampled_from(("b", "c", "d", "z")),
        "eta": st.one_of(
            st.tuples(  # near the formation: what passes the range checks
                st.floats(-4.0, 4.0), st.floats(5.0, 15.0), st.floats(5.0, 15.0),
                st.floats(-20.0, 20.0), st.floats(-20.0, 20.0),
            ),
            st.tuples(_WILD, _WILD, _WILD, _WILD, _WILD),
        ),
        "variances": st.tuples(st.floats(1e-9, 1e12), st.floats(1e-9, 1e12)),
        "correlation": st.floats(-0.999, 0.999),
        "position": st.tuples(_WILD, _WILD),
        "reference": st.one_of(st.none(), st.tuples(_WILD, _WILD)),
        "eta_rate": st.one_of(st.none(), st.tuples(_WILD, _WILD, _WILD, _WILD, _WILD)),
        "healthy": st.booleans(),
        "seq": st.integers(0, 2**40),
        "sent_offset_s": st.one_of(st.just(0.0), st.floats(-30.0, 30.0)),
    }
)


@settings(max_examples=60, deadline=None)
@given(
    ticks=st.lists(st.lists(_MESSAGE, max_size=6), min_size=1, max_size=25),
    command=st.tuples(
        st.floats(-0.5, 0.5), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
        st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
    ),
    own=st.lists(  # the own vehicle's Σ entries (xx, xy, yx, yy), anything a driver may say
        st.one_of(st.none(), st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 4)),
        max_size=25,
    ),
)
@example(  # CI found it: the guard's first correction of an activation was not clipped
    ticks=[[{
        "sender": "b", "eta": (0.0, 5.0, 5.0, 0.0, 0.0), "variances": (1.0, 1.0),
        "correlation": 0.0, "position": (0.0, 4.0), "reference": None, "eta_rate": None,
        "healthy": False, "seq": 0, "sent_offset_s": 0.0,
    }]],
    command=(0.0, 0.0, 0.0, 0.0, 0.0),
    own=[(1e308, 0.0, 0.0, 1e308), (1e308, 1e308, 1e308, 1e308), (1e300, 0.0, 0.0, 1e-300)],
)
def test_whatever_the_neighbours_send_the_reference_moves_at_most_v_max_dt(
    ticks: list[list[dict[str, Any]]],
    command: tuple[float, ...],
    own: list[tuple[float, float, float, float] | None],
) -> None:
    """Issue 9's promise where the data enter: any stream the codec lets through (finite
    numbers, positive-definite Σ, any seq and clock) from members and a non-member, any Σ
    from the own vehicle (through `own_covariance`, as the node passes it), and the agent's
    tick never raises, keeps η and its reference finite, and moves the reference at most
    v_max·Δt per tick (eq. 39–40's true speed limit)."""
    agent = _agent()
    cap_m2 = agent.config.max_sigma_m("a") ** 2
    dt_s = agent.params.dt_s
    step_max_m = agent.params.v_max_m_s * dt_s * (1.0 + 1e-9) + 1e-12
    previous = agent.reference()
    for k, messages in enumerate(ticks):
        now_s = (k + 1) * dt_s
        for m in messages:
            vx, vy = m["variances"]
            cxy = m["correlation"] * float(np.sqrt(vx * vy))
            agent.on_neighbour_state(
                m["sender"],
                np.array(m["eta"]),
                np.array([[vx, cxy], [cxy, vy]]),
                np.array(m["position"]),
                m["healthy"],
                m["seq"],
                received_at_s=now_s - 0.5 * dt_s,
                sent_at_s=now_s - 0.5 * dt_s + m["sent_offset_s"],
                eta_rate=None if m["eta_rate"] is None else np.array(m["eta_rate"]),
                reference_m=None if m["reference"] is None else np.array(m["reference"]),
            )
        raw = own[k] if k < len(own) else None
        reported = SIGMA2 if raw is None else np.reshape(np.array(raw, dtype=np.float64), (2, 2))
        own_m2, trusted = agent.own_covariance(reported)
        eigen_m2 = np.linalg.eigvalsh(own_m2) if np.all(np.isfinite(own_m2)) else [np.nan]
        # as reported, or sized exactly at the cap (never shrunk below it: that would loosen
        # the constraints), and always a covariance
        assert trusted or eigen_m2[-1] == pytest.approx(cap_m2, rel=1e-9), (reported, own_m2)
        assert eigen_m2[0] >= -1e-12 * cap_m2, (reported, own_m2)
        out = agent.tick(now_s, own_m2, np.array(command), active=True)
        assert np.all(np.isfinite(out.eta)) and np.all(np.isfinite(out.reference_m))
        assert float(np.hypot(*(out.reference_m - previous))) <= step_max_m, (k, out)
        previous = out.reference_m


def test_the_own_covariance_passes_as_reported_up_to_the_cap() -> None:
    """`own_covariance` leaves a usable Σ alone, up to and including √λ_max = max_sigma_m;
    beyond it Σ is scaled onto the cap (its shape kept), counted."""
    agent = _agent()
    cap_m2 = agent.own_covariance(np.full((2, 2), np.nan))[0][0, 0]
    assert agent.own_refused == {"own_sigma_invalid": 1}
    for cov in (SIGMA2, np.array([[0.02, 0.01], [0.01, 0.03]]), cap_m2 * np.eye(2)):
        used, trusted = agent.own_covariance(cov)
        assert trusted and np.array_equal(used, cov)
    used, trusted = agent.own_covariance(np.array([[4.0, 1.0], [1.0, 2.0]]) * cap_m2)
    assert not trusted
    np.testing.assert_allclose(np.linalg.eigvalsh(used).max(), cap_m2, rtol=1e-12)
    np.testing.assert_allclose(used[0, 1] / used[0, 0], 0.25, rtol=1e-12)
    assert agent.own_refused == {"own_sigma_invalid": 1, "own_sigma_cap": 1}
