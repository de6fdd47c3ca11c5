"""swarmform.core chance constraint (eqs. 11-27): xi, lambda_max, the eq. 17 bound and a
Monte-Carlo check that a pair held on the bound by step() collides rarely enough."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.core import ControllerParams, Formation, StepInput, make_shape, step, xi_from_p_coll
from swarmform.core.chance import (
    collision_probability_upper,
    lambda_max,
    lambda_max_2x2,
    lambda_max_scalar,
    pair_covariance,
    planned_pair_margin,
    required_distance_m,
)


def test_xi_of_paper_probability() -> None:
    assert xi_from_p_coll(1.5e-3) == pytest.approx(2.9677, abs=1e-3)
    assert xi_from_p_coll(1.5e-3) == pytest.approx(2.967737925, abs=1e-8)
    assert xi_from_p_coll(0.5) == pytest.approx(0.0, abs=1e-15)
    # xi = 3 corresponds to 1.35e-3 (ALGORITHM defect 8)
    assert xi_from_p_coll(1.3498980316e-3) == pytest.approx(3.0, abs=1e-8)
    for bad in (0.0, 1.0, -0.1, 2.0):
        with pytest.raises(ValueError):
            xi_from_p_coll(bad)


def _probabilities_to_compare() -> np.ndarray:
    """(0, 1) densely: log-spaced down to the smallest subnormal, evenly spaced, random bit
    patterns (every exponent alike), and both neighbours of each branch point of Cephes
    ``ndtri`` (exp(-2), 1 - exp(-2), exp(-32) where z = 8, 0.5) and of the ends."""
    rng = np.random.default_rng(12)
    one_bits = np.float64(1.0).view(np.uint64)
    edges = [5e-324, 2.2250738585072014e-308, 1.5e-3, 1.3498980316e-3, 0.5, 1.0 - 2.0**-53]
    for point in (math.exp(-2.0), 1.0 - 0.13533528323661269189, 0.13533528323661269189,
                  math.exp(-32.0), 0.5, 5e-324, 1.0):  # fmt: skip
        below = above = point
        for _ in range(4):
            below, above = math.nextafter(below, 0.0), math.nextafter(above, 1.0)
            edges += [below, above]
    grid = np.concatenate(
        [
            np.logspace(-323.3, math.log10(0.5), 60_000),
            np.linspace(0.0, 1.0, 40_001)[1:-1],
            rng.integers(1, int(one_bits), 60_000, dtype=np.uint64).view(np.float64),
            rng.uniform(0.0, 1.0, 20_000),
            np.asarray(edges, dtype=np.float64),
        ]
    )
    return grid[(grid > 0.0) & (grid < 1.0)]


def test_xi_is_bit_identical_to_scipy_ndtri() -> None:
    """The agent's own Cephes ``ndtri`` port (no scipy.special on its import chain) gives the
    very double ``-scipy.special.ndtri(p)`` gives, for every ``p`` a config accepts and more."""
    from scipy.special import ndtri

    probabilities = _probabilities_to_compare()
    ours = np.array([xi_from_p_coll(float(p)) for p in probabilities])
    theirs = -ndtri(probabilities)
    differ = ours.view(np.uint64) != theirs.view(np.uint64)
    assert not differ.any(), (probabilities[differ][:5], ours[differ][:5], theirs[differ][:5])
    assert probabilities.size > 150_000


@settings(max_examples=100, deadline=None)
@given(
    a=st.floats(0.0, 10.0), c=st.floats(0.0, 10.0), rho=st.floats(-1.0, 1.0)
)
def test_lambda_max_matches_eigvalsh(a: float, c: float, rho: float) -> None:
    b = rho * math.sqrt(a * c)
    ref = float(np.linalg.eigvalsh(np.array([[a, b], [b, c]])).max())
    got = float(lambda_max_2x2(np.array([a]), np.array([b]), np.array([c]))[0])
    assert got == pytest.approx(ref, abs=1e-12 * (1 + a + c))
    assert lambda_max_scalar(a, b, c) == pytest.approx(ref, abs=1e-12 * (1 + a + c))
    assert got >= 0.0


magnitude = st.one_of(st.just(0.0), st.floats(1e-12, 1e12), st.floats(-1e-9, 1e-9))


@settings(max_examples=200, deadline=None)
@given(a=magnitude, b=magnitude, c=magnitude, r=st.floats(0.0, 5.0), xi=st.floats(0.0, 6.0))
def test_float_and_array_evaluations_are_the_same_formula(
    a: float, b: float, c: float, r: float, xi: float
) -> None:
    """lambda_max and eq. 21 are one definition evaluated on floats (math) or arrays
    (numpy): same value to the last bits, for any magnitude and for indefinite input."""
    lam_f = lambda_max(a, b, c)
    lam_a = lambda_max(np.array([a, c]), np.array([b, b]), np.array([c, a]))
    assert isinstance(lam_f, float) and lam_f >= 0.0
    assert lam_a[0] == pytest.approx(lam_f, rel=1e-15, abs=0.0)
    assert lam_a[1] == pytest.approx(lam_f, rel=1e-15, abs=0.0)  # symmetric in a, c
    assert lambda_max_scalar(a, b, c) == lam_f
    assert float(lambda_max_2x2(a, b, c)) == pytest.approx(lam_f, rel=1e-15, abs=0.0)
    d_f = required_distance_m(r, 3.0, xi, lam_f)
    d_a = required_distance_m(np.array([r]), 3.0, xi, lam_a[:1])
    assert isinstance(d_f, float) and d_a[0] == pytest.approx(d_f, rel=1e-15)
    assert d_f == pytest.approx(r + 3.0 + xi * math.sqrt(lam_f), rel=1e-15)


def test_pair_covariance_is_the_symmetrised_sum() -> None:
    rng = np.random.default_rng(3)
    cov = rng.normal(size=(5, 2, 2))
    first, second = np.array([0, 1, 4]), np.array([2, 3, 0])
    sxx, sxy, syy = pair_covariance(cov, first, second)
    total = cov[first] + cov[second]
    np.testing.assert_allclose(sxx, total[:, 0, 0], rtol=1e-15)
    np.testing.assert_allclose(sxy, 0.5 * (total[:, 0, 1] + total[:, 1, 0]), rtol=1e-14)
    np.testing.assert_allclose(syy, total[:, 1, 1], rtol=1e-15)
    assert pair_covariance(cov, first[:0], second[:0])[0].shape == (0,)


def test_planned_margin_and_bound_against_eigvalsh_and_the_direction_variance() -> None:
    """Eq. 21 margin and eq. 17 bound from an independent computation: eigvalsh for
    lambda_jk and sigma^2 = n^T Sigma n along the unit distance direction."""
    rng = np.random.default_rng(11)
    p = 40
    delta = rng.normal(size=(p, 2)) * 6.0
    delta[0] = 0.0  # coincident planned positions: bound 1
    sigma = np.empty((p, 2, 2))
    for k in range(p):
        m = rng.normal(size=(2, 2)) * 0.5
        sigma[k] = m @ m.T
    radius = rng.uniform(0.5, 4.0, p)
    xi = 2.9677
    lam = np.array([np.linalg.eigvalsh(sk).max() for sk in sigma])
    required = radius + xi * np.sqrt(lam)
    margin, distance, sig_planned = planned_pair_margin(
        delta[:, 0], delta[:, 1], sigma[:, 0, 0], sigma[:, 0, 1], sigma[:, 1, 1], required
    )
    bound = collision_probability_upper(distance, sig_planned, radius)
    d = np.hypot(delta[:, 0], delta[:, 1])
    np.testing.assert_allclose(margin, d - required, rtol=1e-13)
    n = delta[1:] / d[1:, None]
    sig = np.sqrt(np.einsum("pi,pij,pj->p", n, sigma[1:], n))
    expect = 0.5 * np.array([math.erfc(-(r - dd) / s / math.sqrt(2.0))
                             for r, dd, s in zip(radius[1:], d[1:], sig, strict=True)])
    np.testing.assert_allclose(bound[1:], expect, rtol=1e-9, atol=1e-300)
    assert bound[0] == 1.0
    empty = planned_pair_margin(*(np.zeros(0),) * 6)
    assert empty[0].shape == empty[1].shape == empty[2].shape == (0,)
    assert collision_probability_upper(empty[1], empty[2], np.zeros(0)).shape == (0,)


def test_collision_bound_finite_and_limits() -> None:
    p = collision_probability_upper(np.array([0.0, 1.0, 5.0]), np.array([0.0, 0.0, 1.0]),
                                    np.array([1.5, 1.5, 1.5]))
    assert np.all(np.isfinite(p))
    assert p[0] == 1.0 and p[1] == 1.0 and p[2] == pytest.approx(0.5 * math.erfc(3.5 / 2**0.5))
    # the deterministic limit (sigma = 0): 1 when d <= R, including d = R, else 0
    p = collision_probability_upper(np.array([1.5, 1.6, 1e300]), np.zeros(3), 1.5)
    np.testing.assert_array_equal(p, [1.0, 0.0, 0.0])
    # a vanishing sigma with a finite gap saturates instead of overflowing
    p = collision_probability_upper(np.array([1.0, 2.0]), np.array([1e-320, 1e-320]), 1.5)
    np.testing.assert_array_equal(p, [1.0, 0.0])


def test_monte_carlo_pair_held_on_the_bound_collides_at_most_p_coll() -> None:
    """Two agents commanded to shrink until the chance constraint stops them; then sample
    their positions around the planned references. Sigma's major axis is along the distance
    vector, the case where the half-space bound (eqs. 14-18) is nearly tight."""
    p_coll = 1.5e-3
    xi = xi_from_p_coll(p_coll)
    base = make_shape("line", 2)
    radii = np.array([0.4, 0.4])
    formation = Formation(base, radii)
    params = ControllerParams(dt_s=0.5, consensus_gain=0.5, normalise_consensus=True,
                              v_max_m_s=50.0, xi=xi, clearance_m=0.2, obstacle_clearance_m=0.5,
                              rho0_m=5.0, apf_gain=0.0, constraint_set="all")
    cov = np.array([np.diag([0.09, 0.01]), np.diag([0.05, 0.02])])
    eta = np.array([0.0, 6.0, 6.0, 0.0, 0.0])
    etas = np.tile(eta, (2, 1))
    for _ in range(200):
        new = []
        for i in range(2):
            res = step(formation, params, StepInput(
                index=i, eta=etas[i], neighbour_etas=etas, consensus_mask=np.ones(2, bool),
                covariances_m2=cov, eta_rate_cmd=np.array([0.0, -1.0, 0.0, 0.0, 0.0]),
                obstacles=np.zeros((0, 3))))
            new.append(res.eta)
        etas = np.array(new)
    diag = res.diagnostics
    assert diag.margin_m[0] == pytest.approx(0.0, abs=1e-6)  # sits on the bound
    assert diag.p_coll_upper[0] == pytest.approx(p_coll, rel=1e-3)
    refs = [res.reference_m]
    refs.insert(0, np.array(formation.base_m[0] * etas[0][1:3] + etas[0][3:5]))
    rng = np.random.default_rng(12345)
    n = 400_000
    p0 = rng.multivariate_normal(refs[0], cov[0], size=n)
    p1 = rng.multivariate_normal(refs[1], cov[1], size=n)
    collided = np.linalg.norm(p0 - p1, axis=1) <= radii.sum() + params.clearance_m
    rate = float(collided.mean())
    # 4 sigma binomial tolerance on the empirical rate
    tol = 4.0 * math.sqrt(p_coll * (1 - p_coll) / n)
    assert rate <= p_coll + tol, (rate, p_coll, tol)
    assert rate > 0.5 * p_coll  # the bound is nearly tight here: the test can see a shift
