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
