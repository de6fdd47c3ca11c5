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

FloatArray = NDArray[np.float64]

RHO_FLOOR_FRACTION = 1e-3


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
    rho_c = max(rho, RHO_FLOOR_FRACTION * rho0_m)
    magnitude = gain * (1.0 / rho_c - 1.0 / rho0_m) / (rho_c * rho_c)
    d = float(dist[k])
    if d > 0.0:
        gx = float(dx[k]) / d
        gy = float(dy[k]) / d
    else:
        gx, gy = 1.0, 0.0
    return magnitude * gx, magnitude * gy, rho
