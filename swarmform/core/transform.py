"""Virtual-rigid-body transformation (ALGORITHM.md / paper eqs. 2-4, 6, 8, 9).

The formation parameter vector is ``eta = (phi_rad, s_x, s_y, t_x_m, t_y_m)`` (eq. 4).
The 2x2 and 2x5 pieces are tiny, so the hot-path helpers (``_jacobian_entries``,
``_pinv_entries``) use plain Python float math: a numpy call costs ~1 us, more than the
whole computation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from swarmform.core.real import floats

FloatArray = NDArray[np.float64]
Eta = NDArray[np.float64]  # (5,): (phi_rad, s_x, s_y, t_x_m, t_y_m), eq. 4

PHI = 0
SX = 1
SY = 2
TX = 3
TY = 4
ETA_SIZE = 5

TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi] (used for consensus differences, ALGORITHM defect 6)."""
    return math.pi - (math.pi - angle_rad) % TWO_PI


def wrap_angles(angles_rad: FloatArray) -> FloatArray:
    """Vectorised :func:`wrap_angle`: map every entry to (-pi, pi]."""
    out: FloatArray = math.pi - np.mod(math.pi - angles_rad, TWO_PI)
    return out


def vrb_xy(eta: Sequence[float], cx: float, cy: float) -> tuple[float, float]:
    """Eq. 2: ``q_i = R(phi) S c_i + t`` on Python floats, for ``eta`` (5 floats) and the
    base coordinate ``c_i = (cx, cy)``."""
    phi, sx, sy, tx, ty = eta[:ETA_SIZE]
    x = sx * cx
    y = sy * cy
    cos_p = math.cos(phi)
    sin_p = math.sin(phi)
    return cos_p * x - sin_p * y + tx, sin_p * x + cos_p * y + ty


def vrb_position(eta: FloatArray, c_i: FloatArray) -> FloatArray:
    """Eq. 2 (:func:`vrb_xy`) for one base coordinate ``c_i`` (2,), as an array."""
    cx, cy = floats(c_i[:2])
    return np.array(vrb_xy(floats(eta[:ETA_SIZE]), cx, cy))


def vrb_positions(eta: FloatArray, base_m: FloatArray) -> FloatArray:
    """Eq. 2 for every row of ``base_m`` (N,2); returns (N,2) VRB positions in metres."""
    phi, sx, sy, tx, ty = floats(eta[:ETA_SIZE])
    cos_p = math.cos(phi)
    sin_p = math.sin(phi)
    # rows of M = R S, so q = base @ M^T + t
    m_t = np.array([[cos_p * sx, sin_p * sx], [-sin_p * sy, cos_p * sy]])
    out: FloatArray = base_m @ m_t + np.array([tx, ty])
    return out


def _jacobian_entries(
    phi: float, sx: float, sy: float, cx: float, cy: float
) -> tuple[float, float, float, float, float, float]:
    """Eq. 8 as floats: the first three columns (d/dphi, d/ds_x, d/ds_y) of both rows.

    The last two columns of J are the identity (d q / d t).
    Returns ``(j00, j01, j02, j10, j11, j12)``.
    """
    cos_p = math.cos(phi)
    sin_p = math.sin(phi)
    return (
        -sin_p * sx * cx - cos_p * sy * cy,
        cos_p * cx,
        -sin_p * cy,
        cos_p * sx * cx - sin_p * sy * cy,
        sin_p * cx,
        cos_p * cy,
    )


def _pinv_entries(
    j: tuple[float, float, float, float, float, float],
) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float],
           tuple[float, float]]:
    """Eq. 9 closed form for J = [M | I] (M 2x3): ``J^+ = J^T (J J^T)^-1``.

    ``J J^T = M M^T + I`` has determinant >= 1, so the inverse always exists.
    Returns the 5 rows of J^+ (5x2) as float pairs.
    """
    j00, j01, j02, j10, j11, j12 = j
    a = j00 * j00 + j01 * j01 + j02 * j02 + 1.0
    b = j00 * j10 + j01 * j11 + j02 * j12
    c = j10 * j10 + j11 * j11 + j12 * j12 + 1.0
    inv_det = 1.0 / (a * c - b * b)
    ia = c * inv_det
    ib = -b * inv_det
    ic = a * inv_det
    return (
        (j00 * ia + j10 * ib, j00 * ib + j10 * ic),
        (j01 * ia + j11 * ib, j01 * ib + j11 * ic),
        (j02 * ia + j12 * ib, j02 * ib + j12 * ic),
        (ia, ib),
        (ib, ic),
    )


def jacobian(eta: FloatArray, c_i: FloatArray) -> FloatArray:
    """Eq. 8: Jacobian (2,5) of ``q_i`` (eq. 2) with respect to ``eta``."""
    j00, j01, j02, j10, j11, j12 = _jacobian_entries(
        float(eta[PHI]), float(eta[SX]), float(eta[SY]), float(c_i[0]), float(c_i[1])
    )
    return np.array([[j00, j01, j02, 1.0, 0.0], [j10, j11, j12, 0.0, 1.0]])


def right_pseudo_inverse(J: FloatArray) -> FloatArray:
    """Eq. 9: right Moore-Penrose pseudo-inverse ``J^T (J J^T)^-1`` of a 2x5 matrix.

    Closed-form 2x2 inverse; falls back to ``np.linalg.pinv`` only if ``J`` is rank
    deficient (never for a Jacobian from :func:`jacobian`, whose ``J J^T`` has det >= 1).
    """
    g = J @ J.T
    a, b, c = float(g[0, 0]), float(g[0, 1]), float(g[1, 1])
    det = a * c - b * b
    if not det > 1e-300 * max(1.0, a * c):
        out_pinv: FloatArray = np.asarray(np.linalg.pinv(J), dtype=np.float64)
        return out_pinv
    inv = np.array([[c, -b], [-b, a]]) / det
    out: FloatArray = J.T @ inv
    return out


def centre_base(coords_m: FloatArray) -> FloatArray:
    """Eq. 6: shift a base configuration (N,2) so its centroid is the origin (eq. 5)."""
    coords = np.asarray(coords_m, dtype=np.float64)
    if coords.ndim != 2 or coords.shape[1] != 2 or coords.shape[0] < 1:
        raise ValueError(f"base configuration must have shape (N, 2), got {coords.shape}")
    centroid: FloatArray = np.mean(coords, axis=0, dtype=np.float64)
    out: FloatArray = coords - centroid
    return out
