"""Scale projection (eqs. 36-38): exact Goldfarb-Idnani solver, PIQP backend, infeasibility."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.core.projection import ProjectionResult, project_exact, project_piqp


def _instance(seed: int, m: int, feasible: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, 2)) * rng.uniform(0.1, 10.0, size=(m, 1))
    inner = rng.normal(size=2) * 5
    b = A @ inner - rng.exponential(size=m) * rng.integers(0, 2, size=m)
    target = rng.normal(size=2) * 8
    if not feasible:
        b = b + 0.0
    return target, A, b


def _assert_kkt(res: ProjectionResult, target: np.ndarray, A: np.ndarray, b: np.ndarray
                ) -> None:
    x = res.scale
    scale = 1.0 + float(np.abs(target).max()) + float(np.abs(x).max())
    norms = np.linalg.norm(A, axis=1)
    slack = (A @ x - b) / norms
    u = res.multipliers
    assert not res.infeasible
    assert np.all(np.isfinite(x))
    assert slack.min() >= -1e-9 * scale  # primal feasibility
    assert u.min() >= 0.0  # dual feasibility
    assert np.max(np.abs(u * norms * slack)) <= 1e-8 * scale  # complementary slackness
    np.testing.assert_allclose(x - target, A.T @ u, atol=1e-8 * scale)  # stationarity
    assert int(np.count_nonzero(u)) <= 2


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 60))
def test_exact_projection_satisfies_kkt(seed: int, m: int) -> None:
    target, A, b = _instance(seed, m)
    _assert_kkt(project_exact(target, A, b), target, A, b)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 60))
def test_exact_agrees_with_piqp(seed: int, m: int) -> None:
    target, A, b = _instance(seed, m)
    r_e = project_exact(target, A, b)
    r_p = project_piqp(target, A, b)
    assert not r_p.infeasible
    scale = 1.0 + float(np.abs(target).max())
    np.testing.assert_allclose(r_e.scale, r_p.scale, atol=1e-7 * scale, rtol=0)
    assert r_e.acted == r_p.acted


def test_feasible_target_is_returned_unchanged() -> None:
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([1.0, 1.0])
    for proj in (project_exact, project_piqp):
        res = proj(np.array([2.0, 3.0]), A, b)
        np.testing.assert_array_equal(res.scale, [2.0, 3.0])
        assert not res.acted and not res.infeasible


def test_two_active_constraints_corner() -> None:
    # the reference code returned the unprojected value here (ALGORITHM defect 7)
    A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    b = np.array([2.0, 3.0, 1.0])
    for proj in (project_exact, project_piqp):
        res = proj(np.array([0.0, 0.0]), A, b)
        np.testing.assert_allclose(res.scale, [2.0, 3.0], atol=1e-8)
        np.testing.assert_array_equal(res.active, [True, True, False])


def test_many_duplicated_constraints_2016_rows() -> None:
    rng = np.random.default_rng(7)
    base = np.abs(rng.normal(size=(20, 2)))  # like the pair normals: the positive quadrant
    A = np.repeat(base, 101, axis=0)[:2016]
    b = A @ np.array([3.0, 3.0]) + 0.5 * np.linalg.norm(A, axis=1)
    target = np.array([0.0, 0.0])
    r_e = project_exact(target, A, b)
    r_p = project_piqp(target, A, b)
    _assert_kkt(r_e, target, A, b)
    np.testing.assert_allclose(r_e.scale, r_p.scale, atol=1e-6)


@pytest.mark.parametrize("proj", [project_exact, project_piqp])
def test_infeasible_is_reported_with_least_violating_scale(proj: object) -> None:
    # x >= 1 and x <= -1 cannot both hold; the least violating x is 0 (violation 1 each)
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    b = np.array([1.0, 1.0, 2.0])
    res = proj(np.array([0.7, 0.0]), A, b)  # type: ignore[operator]
    assert res.infeasible
    assert res.scale[0] == pytest.approx(0.0, abs=1e-8)
    assert res.scale[1] == pytest.approx(2.0, abs=1e-8)  # satisfiable rows still satisfied
    assert np.all(np.isfinite(res.scale))


def test_zero_row_marker_is_infeasible() -> None:
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([3.0, 1.0])
    res = project_exact(np.array([0.0, 0.0]), A, b)
    assert res.infeasible
    np.testing.assert_allclose(res.scale, [1.0, 0.0], atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(2, 30))
def test_random_infeasible_sets_are_reported(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    # half-planes pointing outward from the origin's neighbourhood in all directions
    ang = np.sort(rng.uniform(0, 2 * np.pi, size=m))
    ang = np.concatenate([ang, ang[:1] + np.pi, ang[:1] + 2 * np.pi / 3, ang[:1] - 2 * np.pi / 3])
    A = np.column_stack([np.cos(ang), np.sin(ang)])
    b = np.asarray(rng.uniform(0.5, 3.0, size=A.shape[0]), dtype=np.float64)  # empty set
    for proj in (project_exact, project_piqp):
        res = proj(rng.normal(size=2), A, b)
        assert res.infeasible
        assert np.all(np.isfinite(res.scale))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(2, 30))
def test_least_violating_scale_attains_the_lp_optimum(seed: int, m: int) -> None:
    """The fallback's largest violation is the min-max optimum tau* (an independent HiGHS
    solve of the same LP)."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, size=m))
    ang = np.concatenate([ang, ang[:1] + np.pi, ang[:1] + 2 * np.pi / 3, ang[:1] - 2 * np.pi / 3])
    A = np.column_stack([np.cos(ang), np.sin(ang)])
    b = np.asarray(rng.uniform(0.5, 3.0, size=A.shape[0]), dtype=np.float64)
    k = A.shape[0]
    lp = linprog(
        c=[0.0, 0.0, 1.0],
        A_ub=np.column_stack([-A, -np.ones(k)]),
        b_ub=-b,
        bounds=[(None, None), (None, None), (0.0, None)],
        method="highs",
    )
    assert lp.status == 0
    tau = float(lp.x[2])
    for proj in (project_exact, project_piqp):
        res = proj(rng.normal(size=2), A, b)
        violation = b - A @ res.scale
        assert res.infeasible
        assert tau - 1e-9 <= float(np.max(violation)) <= tau + 1e-8 * (1.0 + tau)


def test_the_infeasible_fallback_imports_no_scipy() -> None:
    """An agent process must not stall on scipy's import (and grow by ~50 MiB) at its first
    infeasible projection, the moment the swarm is closest to a collision."""
    code = (
        "import sys, numpy as np\n"
        "from swarmform.core.projection import project_exact\n"
        "r = project_exact(np.array([0.7, 0.0]), np.array([[1.0, 0.0], [-1.0, 0.0]]),"
        " np.array([1.0, 1.0]))\n"
        "assert r.infeasible, r\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "[]"
