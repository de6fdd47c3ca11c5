"""Chance constraint per pair (ALGORITHM step 3, paper eqs. 11-27).

Collision of i and j means ``||p_i - p_j|| <= r_i + r_j + eps`` (eq. 11). With
``Sigma_ij = Sigma_i + Sigma_j`` (eq. 12), its largest eigenvalue ``lambda_ij`` and
``xi = Phi^-1(1 - p_coll)``, the half-space bound (eqs. 14-18) keeps the collision
probability below ``p_coll`` when ``||delta_ij|| >= r_i + r_j + eps + xi sqrt(lambda_ij)``
(eq. 21), i.e. ``s^T Gamma_ij s >= gamma_ij`` (eqs. 25-27) with the *diagonal*
``Gamma_ij = diag(dc_x^2, dc_y^2)``, ``dc = c_j - c_i``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

FloatArray = NDArray[np.float64]


def xi_from_p_coll(p_coll: float) -> float:
    """Eq. 18: ``xi = Phi^-1(1 - p_coll)``; ``xi(1.5e-3) = 2.9677`` (the paper rounds to 3).

    Raises ``ValueError`` unless ``0 < p_coll < 1``.
    """
    if not (0.0 < p_coll < 1.0):
        raise ValueError(f"p_coll must be in (0, 1), got {p_coll}")
    # ndtri(1 - p) loses digits for tiny p; -ndtri(p) is exact by symmetry.
    return float(-ndtri(p_coll))


def lambda_max_2x2(
    sxx: FloatArray | float, sxy: FloatArray | float, syy: FloatArray | float
) -> FloatArray:
    """Largest eigenvalue of symmetric 2x2 matrices (used in eqs. 21, 27, 45), vectorised.

    ``(a + c)/2 + sqrt(((a - c)/2)^2 + b^2)``, clamped at 0 so that a (numerically) negative
    semidefinite input never yields ``sqrt`` of a negative number downstream.
    """
    half_tr = 0.5 * (np.asarray(sxx) + np.asarray(syy))
    half_diff = 0.5 * (np.asarray(sxx) - np.asarray(syy))
    lam: FloatArray = np.maximum(half_tr + np.hypot(half_diff, sxy), 0.0)
    return lam


def lambda_max_scalar(sxx: float, sxy: float, syy: float) -> float:
    """Scalar float version of :func:`lambda_max_2x2` (hot path, eq. 45)."""
    half_diff = 0.5 * (sxx - syy)
    return max(0.5 * (sxx + syy) + math.hypot(half_diff, sxy), 0.0)


def required_distance_m(
    radius_sum_m: FloatArray, clearance_m: float, xi: float, lambda_max_m2: FloatArray
) -> FloatArray:
    """Eq. 21 right-hand side: ``r_i + r_j + eps + xi sqrt(lambda_ij)``; ``gamma_ij`` (eq. 27)
    is its square."""
    out: FloatArray = radius_sum_m + clearance_m + xi * np.sqrt(lambda_max_m2)
    return out


def collision_probability_upper(
    distance_m: FloatArray, sigma_m: FloatArray, collision_radius_m: FloatArray
) -> FloatArray:
    """Eq. 17: half-space upper bound ``Phi((R - d) / sigma)`` on the collision probability.

    ``d`` is the mean distance, ``sigma^2 = n^T Sigma_ij n`` the variance along the distance
    direction and ``R = r_i + r_j + eps``. A zero ``sigma`` gives the deterministic limit
    (1 when ``d <= R``, else 0); the output is always finite and in [0, 1].
    """
    sig = np.maximum(sigma_m, 1e-300)
    z = (collision_radius_m - distance_m) / sig
    p: FloatArray = ndtr(np.clip(z, -1e300, 1e300))
    return p
