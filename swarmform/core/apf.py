"""Obstacle repulsion by an artificial potential field (paper eqs. 44-47).

Clearance of agent i to circular obstacle o (eq. 45, radius enlarged by the agent's
radius, the obstacle clearance and xi standard deviations):
``rho_o = ||q_i - o|| - (r_o + r_i + eps_obs + xi sqrt(lambda_max(Sigma_i)))``.
The nearest obstacle is the one with the smallest *clearance* ``rho_o`` for every obstacle
alike (the reference code treated the first obstacle differently, ALGORITHM defect 2).
If ``rho < rho_0``: ``v_rep = mu (1/rho - 1/rho_0) (1/rho^2) grad rho`` (eq. 46) with
``grad rho = (q_i - o*) / ||q_i - o*||`` (eq. 47), pointing away from the obstacle.

``rho <= 0`` (already inside the enlarged obstacle) would give an infinite or sign-flipped
(attractive) field; ``rho`` is clamped at ``RHO_FLOOR_FRACTION * rho_0`` (1e-3 rho_0) in
eq. 46, which keeps the push finite, maximal and pointing away. The speed limit (eq. 40)
then bounds the resulting rate. At the obstacle centre exactly, the direction is +x.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from swarmform.core.real import floats
from swarmform.core.transform import _jacobian_entries, _pinv_entries

FloatArray = NDArray[np.float64]

RHO_FLOOR_FRACTION = 1e-3


def _push_m_s(rho_m: float, rho0_m: float, gain: float) -> float:
    """Eq. 46's magnitude ``mu (1/rho - 1/rho_0) / rho^2``, rho clamped at the floor."""
    rho_c = max(rho_m, RHO_FLOOR_FRACTION * rho0_m)
    return gain * (1.0 / rho_c - 1.0 / rho0_m) / (rho_c * rho_c)


def repulsion(
    q_x_m: float,
    q_y_m: float,
    obstacles_m: FloatArray,
    inflation_m: float,
    rho0_m: float,
    gain: float,
) -> tuple[float, float, float]:
    """Eqs. 45-47: ``(v_x, v_y, rho)`` for VRB position ``q`` and obstacles (M,3).

    ``inflation_m = r_i + eps_obs + xi sqrt(lambda_max(Sigma_i))`` is added to every
    obstacle radius. Returns ``(0, 0, +inf)`` when ``M = 0``; ``rho`` is the unclamped
    clearance (m), negative when inside the enlarged obstacle.
    """
    if obstacles_m.shape[0] == 0:
        return 0.0, 0.0, math.inf
    dx = q_x_m - obstacles_m[:, 0]
    dy = q_y_m - obstacles_m[:, 1]
    dist = np.hypot(dx, dy)
    rho_all = dist - obstacles_m[:, 2]
    k = int(rho_all.argmin())
    rho = float(rho_all[k]) - inflation_m
    if not rho < rho0_m:
        return 0.0, 0.0, rho
    magnitude = _push_m_s(rho, rho0_m, gain)
    d = float(dist[k])
    if d > 0.0:
        gx = float(dx[k]) / d
        gy = float(dy[k]) / d
    else:
        gx, gy = 1.0, 0.0
    return magnitude * gx, magnitude * gy, rho


def clearances_m(
    x_m: FloatArray, y_m: FloatArray, obstacles_m: FloatArray, inflation_m: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.intp]]:
    """Eq. 45 for K points ``(x_m, y_m)`` (K,) each at once: ``(rho (K,), dist, dx, dy,
    nearest)``.

    ``rho_k = min_o (||q_k - o|| - r_o) - inflation_k`` (the nearest obstacle by clearance,
    as in :func:`repulsion`); ``dist`` (K,M) centre distances, ``dx``, ``dy`` (K,M) offsets
    ``q_k - o`` and ``nearest`` (K,) the index of each point's nearest obstacle. Requires
    ``M >= 1``.
    """
    dx = x_m[:, None] - obstacles_m[None, :, 0]
    dy = y_m[:, None] - obstacles_m[None, :, 1]
    dist = np.hypot(dx, dy)
    rho_all = dist - obstacles_m[None, :, 2]
    nearest = rho_all.argmin(axis=1)
    rows = np.arange(x_m.shape[0])
    rho: FloatArray = rho_all[rows, nearest] - inflation_m
    return rho, dist, dx, dy, nearest


def repulsion_all(
    eta: FloatArray,
    base_m: FloatArray,
    obstacles_m: FloatArray,
    inflation_m: FloatArray,
    rho0_m: float,
    gain: float,
    participants: NDArray[np.bool_],
) -> FloatArray:
    """The formation-level repulsion rate: ``mean_k J_k⁺ v_rep,k`` over participating agents.

    In the paper every robot adds only its own ``J_i⁺ v_rep,i`` (eq. 43) and consensus
    averages the copies: at agreement the formation moves with the mean of the individual
    rates, but while robots feel different repulsions their copies of η stay apart by
    ``(J_i⁺ v_rep,i − mean)/(λN)`` — the parameter discrepancy the paper's Section VIII-A
    names as the cause of bound violations. Every agent can evaluate every robot's
    repulsion at its own copy of η (it knows every base point and receives every Σ_k), so
    applying the mean directly gives each copy the rate consensus would converge to, and
    the copies no longer drift apart. Eqs. 45–47 for all N robots; ``inflation_m``
    (N,) is ``r_k + ε_obs + ξ√λ_max(Σ_k)``. Returns the (5,) parameter rate.
    """
    out = np.zeros(5)
    if obstacles_m.shape[0] == 0 or not bool(np.any(participants)):
        return out
    phi, sx, sy, tx, ty = floats(eta)
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    cx = base_m[:, 0]
    cy = base_m[:, 1]
    qx = cos_p * sx * cx - sin_p * sy * cy + tx
    qy = sin_p * sx * cx + cos_p * sy * cy + ty
    rho, dist, dx, dy, nearest = clearances_m(qx, qy, obstacles_m, inflation_m)
    acting = np.flatnonzero((rho < rho0_m) & participants)
    if acting.shape[0] == 0:
        return out
    total = [0.0, 0.0, 0.0, 0.0, 0.0]
    # Few robots act at once: plain floats beat numpy's per-call overhead here.
    for rho_k, d, gx_raw, gy_raw, ax, ay in zip(
        rho[acting].tolist(),
        dist[acting, nearest[acting]].tolist(),
        dx[acting, nearest[acting]].tolist(),
        dy[acting, nearest[acting]].tolist(),
        cx[acting].tolist(),
        cy[acting].tolist(),
        strict=True,
    ):
        magnitude = _push_m_s(rho_k, rho0_m, gain)
        gx, gy = (gx_raw / d, gy_raw / d) if d > 0.0 else (1.0, 0.0)
        vx, vy = magnitude * gx, magnitude * gy
        pinv = _pinv_entries(_jacobian_entries(phi, sx, sy, ax, ay))  # eqs. 8-9
        for k in range(5):
            total[k] += pinv[k][0] * vx + pinv[k][1] * vy
    count = float(np.count_nonzero(participants))
    out[:] = [v / count for v in total]
    return out
