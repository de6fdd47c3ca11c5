"""swarmform.core transform (eqs. 2-9), base centring (eq. 6) and shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.core import (
    centre_base,
    jacobian,
    make_shape,
    right_pseudo_inverse,
    vrb_position,
    vrb_positions,
)
from swarmform.core.transform import wrap_angle, wrap_angles

finite = st.floats(-50.0, 50.0, allow_nan=False)
eta_st = st.tuples(st.floats(-7.0, 7.0), finite, finite, finite, finite).map(np.array)
c_st = st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)).map(np.array)


@settings(max_examples=60, deadline=None)
@given(eta=eta_st, c=c_st)
def test_jacobian_matches_central_finite_differences(eta: np.ndarray, c: np.ndarray) -> None:
    J = jacobian(eta, c)
    h = 1e-6
    fd = np.empty((2, 5))
    for k in range(5):
        e = np.zeros(5)
        e[k] = h
        fd[:, k] = (vrb_position(eta + e, c) - vrb_position(eta - e, c)) / (2 * h)
    scale = 1.0 + float(np.max(np.abs(eta[1:3]))) * float(np.max(np.abs(c)))
    np.testing.assert_allclose(J, fd, atol=1e-6 * scale, rtol=0)


@settings(max_examples=60, deadline=None)
@given(eta=eta_st, c=c_st)
def test_right_pseudo_inverse_is_a_right_inverse_and_equals_pinv(
    eta: np.ndarray, c: np.ndarray
) -> None:
    J = jacobian(eta, c)
    Jp = right_pseudo_inverse(J)
    assert Jp.shape == (5, 2)
    np.testing.assert_allclose(J @ Jp, np.eye(2), atol=1e-9)
    np.testing.assert_allclose(Jp, np.linalg.pinv(J), atol=1e-9)


def test_right_pseudo_inverse_rank_deficient_falls_back_to_pinv() -> None:
    J = np.array([[1.0, 0, 0, 0, 0], [2.0, 0, 0, 0, 0]])
    np.testing.assert_allclose(right_pseudo_inverse(J), np.linalg.pinv(J), atol=1e-12)


def test_vrb_position_known_value_from_paper_figure_2() -> None:
    # Fig. 2: phi = pi/4, s = (1, 2), t = (3, 1)
    eta = np.array([math.pi / 4, 1.0, 2.0, 3.0, 1.0])
    q = vrb_position(eta, np.array([1.0, 1.0]))
    r = math.sqrt(0.5)
    np.testing.assert_allclose(q, [3.0 + r * 1 - r * 2, 1.0 + r * 1 + r * 2], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(eta=eta_st, n=st.integers(2, 12), shape=st.sampled_from(["grid", "line", "circle",
                                                                 "triangle"]))
def test_round_trip_positions_recover_parameters(eta: np.ndarray, n: int, shape: str) -> None:
    base = make_shape(shape, n)  # type: ignore[arg-type]
    q = vrb_positions(eta, base)
    for i in range(n):
        np.testing.assert_allclose(q[i], vrb_position(eta, base[i]), atol=1e-9)
    # centred base: the centroid of the VRB is t (eq. 5)
    np.testing.assert_allclose(q.mean(axis=0), eta[3:5], atol=1e-9)
    # and R S = least-squares map from base to (q - t)
    m, *_ = np.linalg.lstsq(base, q - eta[3:5], rcond=None)
    c, s = math.cos(eta[0]), math.sin(eta[0])
    rs = np.array([[c * eta[1], -s * eta[2]], [s * eta[1], c * eta[2]]])
    if np.linalg.matrix_rank(base) == 2:
        np.testing.assert_allclose(m.T, rs, atol=1e-7 * (1 + np.abs(eta).max()))


@pytest.mark.parametrize("shape", ["grid", "line", "circle", "triangle"])
@pytest.mark.parametrize("n", range(2, 21))
def test_shapes_centred_unit_spaced_distinct(shape: str, n: int) -> None:
    base = make_shape(shape, n)  # type: ignore[arg-type]
    assert base.shape == (n, 2)
    np.testing.assert_allclose(base.mean(axis=0), [0.0, 0.0], atol=1e-12)
    d = np.linalg.norm(base[:, None, :] - base[None, :, :], axis=-1)
    d[np.diag_indices(n)] = np.inf
    assert d.min() == pytest.approx(1.0, abs=1e-9)  # neighbours one unit apart, none coincide
    scaled = make_shape(shape, n, spacing_m=2.5)  # type: ignore[arg-type]
    np.testing.assert_allclose(scaled, 2.5 * base, atol=1e-12)


def test_triangle_rows_are_one_two_three() -> None:
    base = make_shape("triangle", 6)
    ys = np.round(base[:, 1], 9)
    counts = sorted(np.unique(ys, return_counts=True)[1].tolist())
    assert counts == [1, 2, 3]


def test_grid_is_near_square() -> None:
    base = make_shape("grid", 12)  # 4 x 3
    assert len(np.unique(np.round(base[:, 0], 9))) == 4
    assert len(np.unique(np.round(base[:, 1], 9))) == 3


def test_make_shape_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        make_shape("grid", 1)
    with pytest.raises(ValueError):
        make_shape("hexagon", 4)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        make_shape("line", 4, spacing_m=0.0)


def test_centre_base() -> None:
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 4.0]])
    out = centre_base(pts)
    np.testing.assert_allclose(out.mean(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(out - pts, np.tile(-pts.mean(axis=0), (3, 1)))
    with pytest.raises(ValueError):
        centre_base(np.zeros((3, 3)))


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-100.0, 100.0))
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert float(wrap_angles(np.array([a]))[0]) == pytest.approx(w, abs=1e-12)


def test_wrap_angle_boundaries() -> None:
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(2 * math.pi - 0.2) == pytest.approx(-0.2)
