"""Consensus term of eq. 10: convergence, wrapped angles, masks, normalisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.core.consensus import consensus_term


def _run(etas: np.ndarray, dt: float, gain: float, normalise: bool, steps: int) -> np.ndarray:
    n = etas.shape[0]
    mask = np.ones(n, dtype=bool)
    for _ in range(steps):
        terms = [consensus_term(etas[i], etas, mask, i, gain, normalise)[0] for i in range(n)]
        etas = etas - dt * np.array(terms)
    return etas


def _spread(etas: np.ndarray) -> float:
    d = etas - etas[0]
    d[:, 0] = np.angle(np.exp(1j * d[:, 0]))
    return float(np.abs(d).max())


@settings(max_examples=20, deadline=None)
@given(n=st.integers(2, 16), frac=st.floats(0.1, 0.95), seed=st.integers(0, 10_000))
def test_all_to_all_consensus_converges_when_dt_lambda_n_below_2(
    n: int, frac: float, seed: int
) -> None:
    dt = 0.1
    gain = frac * 2.0 / (dt * n)
    etas = np.random.default_rng(seed).normal(size=(n, 5))
    etas[:, 0] *= 0.5
    out = _run(etas, dt, gain, False, 400)
    assert _spread(out) < 1e-6 * max(1.0, _spread(etas))


def test_consensus_diverges_above_the_stability_bound() -> None:
    # ALGORITHM: lambda = 4, dt = 0.1 diverges for N >= 5 (dt lambda N > 2)
    etas = np.random.default_rng(3).normal(size=(6, 5)) * 0.01
    etas[:, 0] = 0.0
    out = _run(etas, 0.1, 4.0, False, 60)
    assert _spread(out) > 10 * _spread(etas)


def test_normalised_consensus_converges_for_large_n() -> None:
    etas = np.random.default_rng(4).normal(size=(64, 5))
    etas[:, 0] *= 0.3
    out = _run(etas, 0.1, 8.0, True, 300)  # dt * lambda = 0.8 < 1, independent of N
    assert _spread(out) < 1e-6


def test_wrapped_angles_agree_across_the_seam() -> None:
    phi_a, phi_b = math.pi - 0.1, -math.pi + 0.1
    etas = np.array([[phi_a, 1, 1, 0, 0], [phi_b, 1, 1, 0, 0]], dtype=np.float64)
    term_a = consensus_term(etas[0], etas, np.ones(2, bool), 0, 1.0, False)[0]
    assert term_a[0] == pytest.approx(-0.2)  # a moves towards +pi, i.e. across the seam
    out = _run(etas, 0.1, 2.0, False, 200)
    assert _spread(out) < 1e-9
    # they met at the seam (+-pi), not at 0 by going the long way round
    assert abs(math.cos(out[0, 0]) - (-1.0)) < 1e-9


def test_mask_excludes_stale_rows_and_own_row() -> None:
    etas = np.array([[0.0, 1, 1, 0, 0], [0.0, 2, 1, 0, 0], [0.0, 100, 1, 0, 0]])
    mask = np.array([True, True, False])
    term, used = consensus_term(etas[0], etas, mask, 0, 1.0, False)
    assert used == 1
    np.testing.assert_allclose(term, [0, -1, 0, 0, 0])
    term_n, used_n = consensus_term(etas[0], etas, np.ones(3, bool), 0, 1.0, True)
    assert used_n == 2
    np.testing.assert_allclose(term_n, [0, (-1 - 99) / 2, 0, 0, 0])
    empty, none = consensus_term(etas[0], etas, np.zeros(3, bool), 0, 1.0, True)
    assert none == 0 and not empty.any()


@pytest.mark.parametrize("normalise", [False, True])
@pytest.mark.parametrize("n", [2, 5, 16])
def test_stability_number_predicts_convergence(n: int, normalise: bool) -> None:
    from swarmform.core.consensus import consensus_stability_number

    etas = np.random.default_rng(n).normal(size=(n, 5)) * 0.01
    etas[:, 0] = 0.0
    dt = 0.1
    for number, converges in ((1.9, True), (2.1, False)):
        unit = consensus_stability_number(dt, 1.0, n, normalise)
        gain = number / unit
        assert consensus_stability_number(dt, gain, n, normalise) == pytest.approx(number)
        out = _run(etas, dt, gain, normalise, 400)
        assert (_spread(out) < 1e-3 * _spread(etas)) == converges


def test_wmsr_leaves_out_up_to_f_values_on_each_side_per_component() -> None:
    own = np.array([0.0, 10.0, 10.0, 0.0, 0.0])
    rows = np.array(
        [
            own,
            [0.0, 10.2, 9.9, 50.0, 0.1],  # the only one with a large t_x
            [0.0, 9.8, 10.1, 0.1, -0.1],
            [0.0, 10.1, 10.0, -0.1, 0.2],
        ]
    )
    term, used = consensus_term(own, rows, np.ones(4, bool), 0, 1.0, True, trim_f=1)
    assert used == 3
    # s_x: above 10.2 and 10.1 (the larger goes), below 9.8 (goes): only 10.1 is kept.
    # t_x: above 50 and 0.1 (50 goes), below -0.1 (goes): 0.1 is kept.
    np.testing.assert_allclose(-term, [0.0, 0.1, 0.0, 0.1, 0.1], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), attacker=st.floats(-1e6, 1e6))
def test_wmsr_keeps_every_update_within_the_normal_values(seed: int, attacker: float) -> None:
    """One member broadcasting anything (F = 1, N = 7 ≥ 3F + 1): the normal members' values
    stay within their initial range and converge, whatever it sends."""
    rng = np.random.default_rng(seed)
    etas = rng.normal(size=(7, 5))
    etas[:, 0] *= 0.3
    low, high = etas[1:].min(axis=0), etas[1:].max(axis=0)
    mask = np.ones(7, dtype=bool)
    for k in range(300):
        etas[0] = attacker * (1 if k % 2 else -1)  # the misbehaving member, row 0
        etas[0, 0] = 0.0
        terms = [consensus_term(etas[i], etas, mask, i, 4.0, True, trim_f=1)[0] for i in range(7)]
        etas[1:] = etas[1:] - 0.1 * np.array(terms[1:])
    assert (etas[1:] >= low - 1e-9).all() and (etas[1:] <= high + 1e-9).all()
    assert _spread(etas[1:]) < 1e-3


def _delayed_run(n: int, gain: float, normalise: bool, delay: int, steps: int) -> np.ndarray:
    """Own copy current, each neighbour's copy a random 0..`delay` ticks old (per link and
    tick): every agent's value over time, (steps + 1, n) of the t_x component."""
    rng = np.random.default_rng(7)
    history = [rng.normal(size=(n, 5)) * 0.01]
    history[0][:, 0] = 0.0
    history[0][0, 3] = 1.0  # one copy away from the others, which agree
    mask = np.ones(n, dtype=bool)
    for k in range(steps):
        now = history[-1]
        new = now.copy()
        for i in range(n):
            seen = np.array(
                [history[max(0, k - int(rng.integers(0, delay + 1)))][j] for j in range(n)]
            )
            seen[i] = now[i]
            new[i] = now[i] - 0.1 * consensus_term(now[i], seen, mask, i, gain, normalise)[0]
        history.append(new)
    return np.array([h[:, 3] for h in history])


@pytest.mark.parametrize("delay", [1, 3, 5])
def test_a_convex_update_never_leaves_the_range_of_the_copies_through_delay(delay: int) -> None:
    """Issue 9 item 4: with a non-negative self-weight (Δt·λ·(N−1) ≤ 1, own copy current,
    neighbours' copies late by up to `delay` ticks) every new value is a convex combination of
    values already held, so no copy ever leaves the initial range, and they agree; with the
    paper's λ = 4 at N = 4 (self-weight 1 − 1.2 < 0) a copy overshoots that range."""
    from swarmform.core.consensus import consensus_convexity_number

    assert consensus_convexity_number(0.1, 4.0, 4, True) == pytest.approx(0.4)
    assert consensus_convexity_number(0.1, 4.0, 4, False) == pytest.approx(1.2)
    for gain, normalise in ((4.0, True), (10.0 / 3.0, False)):
        values = _delayed_run(4, gain, normalise, delay, 300)
        low, high = values[0].min(), values[0].max()
        assert values.min() >= low - 1e-12 and values.max() <= high + 1e-12
        assert np.ptp(values[-1]) < 1e-6
    paper = _delayed_run(4, 4.0, False, delay, 300)
    assert paper.min() < paper[0].min() - 1e-3 or paper.max() > paper[0].max() + 1e-3
