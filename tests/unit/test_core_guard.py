"""The separation guard's quick check (`core.guard.provably_clear`) is sound: whenever it
settles a tick without building the rows, no row is violated at the proposal — over few
neighbours (the float loop) and many (the vectorised bound first), obstacles alike."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.core.guard import (
    AGE,
    ALONE,
    SLACK_TOL_M,
    SMALL_ROWS,
    GuardParams,
    Neighbours,
    guard_reference,
    guard_rows,
    provably_clear,
)

PARAMS = GuardParams(dt_s=0.1, v_max_m_s=2.0, clearance_m=3.0, xi=2.9677, obstacle_clearance_m=0.5)


def _covariances(rng: np.random.Generator, k: int, sigma_m: float) -> np.ndarray:
    a = rng.uniform(0.05, 1.0, size=(k, 2)) * sigma_m**2
    th = rng.uniform(0.0, math.pi, size=k)
    c, s = np.cos(th), np.sin(th)
    out = np.empty((k, 2, 2))
    out[:, 0, 0] = c * c * a[:, 0] + s * s * a[:, 1]
    out[:, 1, 1] = s * s * a[:, 0] + c * c * a[:, 1]
    out[:, 0, 1] = out[:, 1, 0] = c * s * (a[:, 0] - a[:, 1])
    return out


def _instance(
    seed: int, k: int, m: int, spread_m: float, sigma_m: float, lag_m: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Neighbours, np.ndarray]:
    rng = np.random.default_rng(seed)
    anchor = rng.uniform(-5.0, 5.0, size=2)
    step = rng.normal(size=2)
    proposed = anchor + step / max(np.linalg.norm(step), 1e-12) * rng.uniform(0.0, 0.3)
    reference = anchor + rng.uniform(-spread_m, spread_m, size=(k, 2))
    position = reference + rng.normal(scale=lag_m, size=(k, 2))  # a vehicle off its reference
    nb = Neighbours.of(
        reference,
        position,
        _covariances(rng, k, sigma_m),
        rng.uniform(0.2, 1.0, size=k),
        rng.choice([0.05, 0.1, 0.3, 2.0], size=k),
        rng.random(k) < 0.8,
    )
    obstacles = np.column_stack(
        [anchor + rng.uniform(-spread_m, spread_m, size=(m, 2)), rng.uniform(0.1, 2.0, size=m)]
    )
    own_cov = _covariances(rng, 1, sigma_m)[0]
    return anchor, proposed, own_cov, nb, obstacles


def _worst_slack_m(
    anchor: np.ndarray, proposed: np.ndarray, own_cov: np.ndarray, nb: Neighbours, obs: np.ndarray
) -> float:
    normals, beta, _owner = guard_rows(anchor, proposed, 0.5, own_cov, nb, PARAMS, obs)
    return float((normals @ proposed - beta).min()) if beta.shape[0] else math.inf


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.sampled_from([0, 1, 3, SMALL_ROWS, SMALL_ROWS + 1, 40, 63]),
    m=st.sampled_from([0, 3, SMALL_ROWS + 2]),
    spread_m=st.sampled_from([6.0, 20.0, 60.0]),
    sigma_m=st.sampled_from([0.05, 0.3, 2.0]),
    lag_m=st.sampled_from([0.5, 8.0]),
)
def test_the_quick_check_never_clears_a_violated_row(
    seed: int, k: int, m: int, spread_m: float, sigma_m: float, lag_m: float
) -> None:
    anchor, proposed, own_cov, nb, obs = _instance(seed, k, m, spread_m, sigma_m, lag_m)
    clear = provably_clear(anchor, proposed, 0.5, own_cov, nb, PARAMS, obs)
    worst = _worst_slack_m(anchor, proposed, own_cov, nb, obs)
    if clear:
        scale_m = 1.0 + abs(float(proposed[0])) + abs(float(proposed[1]))
        assert worst >= -SLACK_TOL_M * scale_m
    result = guard_reference(proposed, anchor, 0.5, own_cov, nb, PARAMS, obs)
    if result.acted:  # a correction moves at most v_max dt from the reference in force
        assert math.hypot(*(result.reference_m - anchor)) <= PARAMS.v_max_m_s * PARAMS.dt_s + 1e-9
    else:
        assert result.reference_m is proposed


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.sampled_from([3, SMALL_ROWS + 1, 63]),
    by_position=st.booleans(),
    distance_m=st.floats(0.0, 14.0),
    age_s=st.sampled_from([0.1, 0.3, 2.0]),
    following=st.booleans(),
)
def test_one_neighbour_near_its_row_among_far_ones(
    seed: int, k: int, by_position: bool, distance_m: float, age_s: float, following: bool
) -> None:
    """Where the quick check's bounds are tight: a single neighbour at any distance from the
    proposal, by its reported position (its reference far) or by its reference."""
    anchor, proposed, own_cov, nb, obs = _instance(seed, k, 3, 400.0, 0.3)
    table = nb.table.copy()
    rng = np.random.default_rng(seed)
    u = rng.normal(size=2)
    u /= max(float(np.linalg.norm(u)), 1e-12)
    near, far = proposed + distance_m * u, proposed + 40.0 * u
    table[0, 0:2] = far if by_position else near
    table[0, 2:4] = near if by_position else far
    table[:, AGE] = 0.1  # the others fresh: the bound's largest age is this one's
    table[0, AGE] = age_s
    table[0, ALONE] = 0.0 if following else 1.0
    one = Neighbours(table)
    if provably_clear(anchor, proposed, 0.5, own_cov, one, PARAMS, obs):
        scale_m = 1.0 + abs(float(proposed[0])) + abs(float(proposed[1]))
        assert _worst_slack_m(anchor, proposed, own_cov, one, obs) >= -SLACK_TOL_M * scale_m


def test_the_quick_check_is_not_trivially_clear() -> None:
    """Sparse swarms are cleared by the bound and the float loop alike; a neighbour reported
    at the proposal is not cleared, on either path."""
    for k in (3, 63):
        anchor, proposed, own_cov, nb, obs = _instance(7, k, 3, 400.0, 0.05)
        assert provably_clear(anchor, proposed, 0.5, own_cov, nb, PARAMS, obs)
        table = nb.table.copy()
        table[k // 2, 2:4] = proposed
        near = Neighbours(table)
        assert not provably_clear(anchor, proposed, 0.5, own_cov, near, PARAMS, obs)
        assert _worst_slack_m(anchor, proposed, own_cov, near, obs) < 0.0
        assert guard_reference(proposed, anchor, 0.5, own_cov, near, PARAMS, obs).acted


def test_neighbours_of_keeps_every_field() -> None:
    rng = np.random.default_rng(3)
    ref, pos = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    cov, radius, age = _covariances(rng, 5, 0.2), rng.random(5), rng.random(5)
    nb = Neighbours.of(ref, pos, cov, radius, age, np.array([True, False, True, True, False]))
    np.testing.assert_array_equal(nb.reference_m, ref)
    np.testing.assert_array_equal(nb.position_m, pos)
    np.testing.assert_array_equal(nb.covariance_m2, cov)
    np.testing.assert_array_equal(nb.radius_m, radius)
    np.testing.assert_array_equal(nb.age_s, age)
    assert nb.following.tolist() == [True, False, True, True, False]


@settings(max_examples=200, deadline=None)
@given(
    angle=st.floats(0.0, 2 * np.pi),
    distance_m=st.floats(0.0, 50.0),
    far_m=st.floats(30.0, 1e4),
)
def test_a_proposal_beyond_reach_of_the_reference_in_force_is_brought_back(
    angle: float, distance_m: float, far_m: float
) -> None:
    """Reach (module docstring): whatever the proposal, the reference returned is within
    v_max dt of P; a clear proposal within reach is returned untouched."""
    anchor = np.array([3.0, -2.0])
    proposed = anchor + distance_m * np.array([np.cos(angle), np.sin(angle)])
    nb = Neighbours.of(
        np.array([[far_m, far_m]]), np.array([[far_m, far_m]]), np.array([0.01 * np.eye(2)]),
        np.array([0.5]), np.array([0.0]), np.array([True]),
    )
    result = guard_reference(proposed, anchor, 0.5, 0.01 * np.eye(2), nb, PARAMS)
    limit_m = PARAMS.v_max_m_s * PARAMS.dt_s
    moved_m = float(np.hypot(*(result.reference_m - anchor)))
    assert moved_m <= limit_m * (1 + 1e-9)
    if distance_m <= limit_m:
        assert not result.acted and np.array_equal(result.reference_m, proposed)
    else:
        assert result.acted and moved_m == pytest.approx(limit_m)
