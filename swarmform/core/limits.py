"""Velocity limit (paper eqs. 39-40) and Euler update (eq. 42).

The limit is applied to ``||J eta_dot||`` itself (no extra gain: ALGORITHM defect 4 had
``Kv = 0.25``, an effective 8 m/s instead of 2). Scaling the *whole* rate by
``beta <= 1`` keeps the projected scale feasible: the new scale
``s + dt beta (proj - s)`` is a convex combination of two feasible points when
``dt beta <= 1`` (eq. 42 with ``dt <= 1``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from swarmform.core.transform import _jacobian_entries

FloatArray = NDArray[np.float64]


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
    r = tuple(float(v) for v in eta_rate[:5])
    beta = speed_factor(jac, (r[0], r[1], r[2], r[3], r[4]), v_max_m_s)
    out: FloatArray = np.asarray(eta_rate, dtype=np.float64) * beta
    return out, beta < 1.0


def euler_update(eta: FloatArray, eta_rate: FloatArray, dt_s: float) -> FloatArray:
    """Eq. 42: ``eta + dt eta_dot`` (``phi`` is not wrapped, so the update is exact)."""
    out: FloatArray = eta + dt_s * eta_rate
    return out
