"""Velocity limit (paper eqs. 39-40), the true per-tick displacement limit, and Euler (eq. 42).

Eq. 40 limits the *linearised* reference velocity ``||J eta_dot||`` (no extra gain:
ALGORITHM defect 4 had ``Kv = 0.25``, an effective 8 m/s instead of 2). That is not a bound
on what the vehicle is sent: the reference moves by ``q_i(eta_new) - q_i(eta)``, which
differs from ``dt J eta_dot`` by the curvature of eq. 2 in ``phi`` and ``s``; a huge rate
(a repulsion inflated by a covariance of 1e12 m^2, issue 9 item 2) can rotate the
formation by a large angle in one tick, and with ``repulsion_set = "all"`` a copy of eta
moves every robot's reference, not only the own one.

:func:`displacement_factor` therefore checks the actual displacement of every point that
the copy moves and shrinks the step ``alpha dt eta_dot`` until
``max_k ||q_k(eta + alpha dt eta_dot; c'_k) - q_k(eta; c_k)|| <= v_max dt``. ``c'`` is the
base configuration of the new reference and ``c`` that of the previous one (they differ
only during a shape morph, :mod:`swarmform.core.morph`, whose base motion alone stays below
the limit). Scaling the *whole* rate by ``alpha in [0, 1]`` keeps the projected scale
feasible: the new scale ``s + dt alpha beta (proj - s)`` is a convex combination of two
feasible points when ``dt alpha beta <= 1`` (eq. 42 with ``dt <= 1``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from swarmform.core.real import floats
from swarmform.core.transform import _jacobian_entries

FloatArray = NDArray[np.float64]
StepLike = FloatArray | Sequence[float]

DISPLACEMENT_REL_TOL = 1e-9
"""Relative slack on ``v_max dt`` (rounding in eq. 2 at large coordinates)."""
_BISECTIONS = 48
"""Halvings of the step factor when the first, linear guess does not meet the limit."""


def speed_factor(
    jac: tuple[float, float, float, float, float, float],
    rate: tuple[float, float, float, float, float],
    v_max_m_s: float,
) -> float:
    """Eq. 40: ``beta = v_max / ||J eta_dot||`` if that exceeds ``v_max``, else 1."""
    j00, j01, j02, j10, j11, j12 = jac
    r0, r1, r2, r3, r4 = rate
    vx = j00 * r0 + j01 * r1 + j02 * r2 + r3
    vy = j10 * r0 + j11 * r1 + j12 * r2 + r4
    speed = math.hypot(vx, vy)
    if speed > v_max_m_s:
        return v_max_m_s / speed
    return 1.0


def limit_speed(
    eta: FloatArray, c_i: FloatArray, eta_rate: FloatArray, v_max_m_s: float
) -> tuple[FloatArray, bool]:
    """Eqs. 39-40 on arrays: the rate scaled so that ``||J eta_dot|| <= v_max``.

    Returns ``(rate, limited)``.
    """
    jac = _jacobian_entries(float(eta[0]), float(eta[1]), float(eta[2]),
                            float(c_i[0]), float(c_i[1]))
    r = floats(eta_rate[:5])
    beta = speed_factor(jac, (r[0], r[1], r[2], r[3], r[4]), v_max_m_s)
    out: FloatArray = np.asarray(eta_rate, dtype=np.float64) * beta
    return out, beta < 1.0


def _matrix(phi: float, sx: float, sy: float) -> tuple[float, float, float, float]:
    """``M = R(phi) S`` of eq. 2, row-major."""
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    return cos_p * sx, -sin_p * sy, sin_p * sx, cos_p * sy


def point_displacement_m(
    eta: Sequence[float],
    step: Sequence[float],
    base_new: tuple[float, float],
    base_old: tuple[float, float],
) -> float:
    """``||q(eta + step; c') - q(eta; c)||`` (eq. 2) of one point, on floats: the step's own
    reference checks this first (:func:`displacement_factor` only when it exceeds the
    limit)."""
    phi, sx, sy, _tx, _ty = eta
    dphi, dsx, dsy, dtx, dty = step
    a0, a1, a2, a3 = _matrix(phi, sx, sy)
    b0, b1, b2, b3 = _matrix(phi + dphi, sx + dsx, sy + dsy)
    nx, ny = base_new
    ox, oy = base_old
    dx = b0 * nx + b1 * ny + dtx - (a0 * ox + a1 * oy)
    dy = b2 * nx + b3 * ny + dty - (a2 * ox + a3 * oy)
    return math.hypot(dx, dy)


def max_displacement_m(
    eta: StepLike,
    step: StepLike,
    base_new_m: FloatArray,
    base_old_m: FloatArray,
) -> float:
    """``max_k ||q_k(eta + step; c'_k) - q_k(eta; c_k)||`` (eq. 2) over the rows of the
    (K,2) ``base_new_m`` (c') and ``base_old_m`` (c)."""
    if base_new_m.shape[0] == 1:
        nx, ny = floats(base_new_m[0])
        ox, oy = floats(base_old_m[0])
        return point_displacement_m(floats(eta), floats(step), (nx, ny), (ox, oy))
    phi, sx, sy, _tx, _ty = floats(eta)
    dphi, dsx, dsy, dtx, dty = floats(step)
    a0, a1, a2, a3 = _matrix(phi, sx, sy)
    b0, b1, b2, b3 = _matrix(phi + dphi, sx + dsx, sy + dsy)
    new_x, new_y = base_new_m[:, 0], base_new_m[:, 1]
    old_x, old_y = base_old_m[:, 0], base_old_m[:, 1]
    vx = b0 * new_x + b1 * new_y - a0 * old_x - a1 * old_y + dtx
    vy = b2 * new_x + b3 * new_y - a2 * old_x - a3 * old_y + dty
    return float(np.sqrt(np.max(vx * vx + vy * vy)))


def displacement_factor(
    eta: StepLike,
    step: StepLike,
    base_new_m: FloatArray,
    base_old_m: FloatArray,
    limit_m: float,
) -> float:
    """The largest found ``alpha in [0, 1]`` with
    ``max_displacement_m(eta, alpha * step, c', c) <= limit_m`` (module docstring).

    1 when the whole step meets the limit; otherwise the linear guess
    ``alpha = limit / displacement`` (exact when eq. 2 is linear along the step and the base
    does not move), and if that still moves too far, bisection on ``[0, guess]`` keeping
    the lower end, which always meets the limit. 0 when not even ``alpha = 0`` does (the
    base alone moves too far; the caller's morph schedule prevents that).
    """
    tol_m = limit_m * (1.0 + DISPLACEMENT_REL_TOL)
    moved = max_displacement_m(eta, step, base_new_m, base_old_m)
    if moved <= tol_m:
        return 1.0
    if not math.isfinite(moved):
        moved = math.inf
    s = floats(step)

    def fits(alpha: float) -> bool:
        scaled = tuple(alpha * v for v in s)
        return max_displacement_m(eta, scaled, base_new_m, base_old_m) <= tol_m

    if not fits(0.0):
        return 0.0
    guess = limit_m / moved if math.isfinite(moved) else 0.0
    if guess > 0.0 and fits(guess):
        return guess
    lo, hi = 0.0, guess if guess > 0.0 else 1.0
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if fits(mid):
            lo = mid
        else:
            hi = mid
    return lo


def euler_update(eta: FloatArray, eta_rate: FloatArray, dt_s: float) -> FloatArray:
    """Eq. 42: ``eta + dt eta_dot`` (``phi`` is not wrapped, so the update is exact)."""
    out: FloatArray = eta + dt_s * eta_rate
    return out
