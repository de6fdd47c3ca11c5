"""Chance constraint per pair (ALGORITHM step 3, paper eqs. 11-27) and its obstacle form (eq. 45).

Collision of i and j means ``||p_i - p_j|| <= r_i + r_j + eps`` (eq. 11). With
``Sigma_ij = Sigma_i + Sigma_j`` (eq. 12), its largest eigenvalue ``lambda_ij`` and
``xi = Phi^-1(1 - p_coll)`` (eq. 18), the half-space bound (eqs. 14-18) keeps the collision
probability below ``p_coll`` when ``||delta_ij|| >= r_i + r_j + eps + xi sqrt(lambda_ij)``
(eq. 21), i.e. ``s^T Gamma_ij s >= gamma_ij`` (eqs. 25-27) with the *diagonal*
``Gamma_ij = diag(dc_x^2, dc_y^2)``, ``dc = c_j - c_i``.

Each equation is defined once, here:

- eq. 12: :func:`pair_covariance` (with :func:`symmetric_entries`);
- ``lambda_max`` of a symmetric 2x2 matrix (eqs. 21, 27 and 45): :func:`lambda_max`;
  :func:`lambda_max_2x2` and :func:`lambda_max_scalar` are its array and float entry points;
- eq. 17: :func:`collision_probability_upper`;
- eq. 18: :func:`xi_from_p_coll`;
- eq. 21: :func:`required_distance_m`, also eq. 45's obstacle inflation
  ``r_i + eps_obs + xi sqrt(lambda_max(Sigma_i))`` (the same form with one radius);
- eqs. 19-21 at a planned configuration (the step's diagnostics): :func:`planned_pair_margin`,
  whose distance and sigma give eq. 17's bound (:func:`collision_probability_upper`).

:func:`lambda_max` and :func:`required_distance_m` take Python floats or float64 arrays
(:mod:`swarmform.core.real`) and evaluate the *same* expression on either.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from swarmform.core.real import Real, hypot, non_negative, sqrt

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def xi_from_p_coll(p_coll: float) -> float:
    """Eq. 18: ``xi = Phi^-1(1 - p_coll)``; ``xi(1.5e-3) = 2.9677`` (the paper rounds to 3).

    Raises ``ValueError`` unless ``0 < p_coll < 1``.
    """
    if not (0.0 < p_coll < 1.0):
        raise ValueError(f"p_coll must be in (0, 1), got {p_coll}")
    # ndtri(1 - p) loses digits for tiny p; -ndtri(p) is exact by symmetry.
    return -_ndtri(p_coll)


# Cephes ``ndtri`` coefficients (Moshier, Cephes Math Library 2.1, 1989), as in SciPy's xsf.
_NDTRI_P0 = (
    -5.99633501014107895267e1, 9.80010754185999661536e1, -5.66762857469070293439e1,
    1.39312609387279679503e1, -1.23916583867381258016e0,
)  # fmt: skip
_NDTRI_Q0 = (
    1.95448858338141759834e0, 4.67627912898881538453e0, 8.63602421390890590575e1,
    -2.25462687854119370527e2, 2.00260212380060660359e2, -8.20372256168333339912e1,
    1.59056225126211695515e1, -1.18331621121330003142e0,
)  # fmt: skip
_NDTRI_P1 = (
    4.05544892305962419923e0, 3.15251094599893866154e1, 5.71628192246421288162e1,
    4.40805073893200834700e1, 1.46849561928858024014e1, 2.18663306850790267539e0,
    -1.40256079171354495875e-1, -3.50424626827848203418e-2, -8.57456785154685413611e-4,
)  # fmt: skip
_NDTRI_Q1 = (
    1.57799883256466749731e1, 4.53907635128879210584e1, 4.13172038254672030440e1,
    1.50425385692907503408e1, 2.50464946208309415979e0, -1.42182922854787788574e-1,
    -3.80806407691578277194e-2, -9.33259480895457427372e-4,
)  # fmt: skip
_NDTRI_P2 = (
    3.23774891776946035970e0, 6.91522889068984211695e0, 3.93881025292474443415e0,
    1.33303460815807542389e0, 2.01485389549179081538e-1, 1.23716634817820021358e-2,
    3.01581553508235416007e-4, 2.65806974686737550832e-6, 6.23974539184983293730e-9,
)  # fmt: skip
_NDTRI_Q2 = (
    6.02427039364742014255e0, 3.67983563856160859403e0, 1.37702099489081330271e0,
    2.16236993594496635890e-1, 1.34204006088543189037e-2, 3.28014464682127739104e-4,
    2.89247864745380683936e-6, 6.79019408009981274425e-9,
)  # fmt: skip
_SQRT_2PI = 2.50662827463100050242e0
_EXP_MINUS_2 = 0.13533528323661269189


def _horner(x: float, coefficients: tuple[float, ...], leading: float | None = None) -> float:
    """Cephes ``polevl`` (``leading`` None: highest coefficient first) and ``p1evl``
    (``leading`` 1.0, omitted from ``coefficients``), in the same operation order."""
    acc = coefficients[0] if leading is None else x + coefficients[0]
    for c in coefficients[1:]:
        acc = acc * x + c
    return acc


def _ndtri(y: float) -> float:
    """``Phi^-1(y)`` for ``0 < y < 1``: a line-by-line port of Cephes ``ndtri`` as SciPy
    ships it (``xsf/include/xsf/cephes/ndtri.h``, the code behind ``scipy.special.ndtri``).

    Why a port: ``scipy.special`` costs an agent process ~26 MiB and ~0.2 s of import for
    this one call, and the standard library's ``NormalDist().inv_cdf`` (a different
    algorithm) differs from it in the last bit at the default ``p_coll``, which changes
    flights. The same IEEE operations in the same order, with libm's ``log`` and the correctly
    rounded ``sqrt``, give the same double: ``tests/unit/test_core_chance.py`` compares it with
    ``scipy.special.ndtri`` bit for bit over a dense grid and the edge values. (A build of
    SciPy that fuses multiply-adds, e.g. on some ARM compilers, could differ; that test
    would say so on that machine.)
    """
    code = True
    if y > 1.0 - _EXP_MINUS_2:
        y = 1.0 - y
        code = False
    if y > _EXP_MINUS_2:
        w = y - 0.5
        w2 = w * w
        return (w + w * (w2 * _horner(w2, _NDTRI_P0) / _horner(w2, _NDTRI_Q0, 1.0))) * _SQRT_2PI
    x = math.sqrt(-2.0 * math.log(y))
    x0 = x - math.log(x) / x
    z = 1.0 / x
    if x < 8.0:
        x1 = z * _horner(z, _NDTRI_P1) / _horner(z, _NDTRI_Q1, 1.0)
    else:
        x1 = z * _horner(z, _NDTRI_P2) / _horner(z, _NDTRI_Q2, 1.0)
    x = x0 - x1
    return -x if code else x


def symmetric_entries(xx: Real, xy: Real, yx: Real, yy: Real) -> tuple[Real, Real, Real]:
    """``(xx, (xy + yx) / 2, yy)``: a 2x2 covariance read as the symmetric matrix it stands
    for (a slightly asymmetric input, e.g. after rounding, is not rejected). Floats or
    arrays."""
    return xx, 0.5 * (xy + yx), yy


def pair_covariance(
    covariances_m2: FloatArray, first: IntArray, second: IntArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. 12: :func:`symmetric_entries` of ``Sigma_jk = Sigma_j + Sigma_k`` for pairs
    ``(first[p], second[p])`` of the (N,2,2) covariances."""
    flat = covariances_m2.reshape(-1, 4)
    s = flat[first]
    s += flat[second]
    return symmetric_entries(s[:, 0], s[:, 1], s[:, 2], s[:, 3])


def lambda_max(sxx: Real, sxy: Real, syy: Real) -> Real:
    """Largest eigenvalue of the symmetric 2x2 matrix ``[[sxx, sxy], [sxy, syy]]``.

    ``(a + c)/2 + hypot((a - c)/2, b)``, clamped at 0 so that a (numerically) negative
    semidefinite input never yields ``sqrt`` of a negative number downstream. Floats in,
    float out; arrays in, array out.
    """
    return non_negative(0.5 * (sxx + syy) + hypot(0.5 * (sxx - syy), sxy))


def lambda_max_2x2(
    sxx: FloatArray | float, sxy: FloatArray | float, syy: FloatArray | float
) -> FloatArray:
    """:func:`lambda_max` on arrays (any broadcastable shapes; floats are promoted)."""
    return lambda_max(
        np.asarray(sxx, dtype=np.float64),
        np.asarray(sxy, dtype=np.float64),
        np.asarray(syy, dtype=np.float64),
    )


def lambda_max_scalar(sxx: float, sxy: float, syy: float) -> float:
    """:func:`lambda_max` on Python floats."""
    return lambda_max(float(sxx), float(sxy), float(syy))


def required_distance_m(
    radius_sum_m: Real, clearance_m: float, xi: float, lambda_max_m2: Real
) -> Real:
    """Eq. 21 right-hand side ``r_i + r_j + eps + xi sqrt(lambda_ij)``; ``gamma_ij``
    (eq. 27) is its square. With one radius and ``eps_obs`` it is eq. 45's obstacle
    inflation ``r_i + eps_obs + xi sqrt(lambda_max(Sigma_i))``."""
    return radius_sum_m + clearance_m + xi * sqrt(lambda_max_m2)


def collision_probability_upper(
    distance_m: FloatArray, sigma_m: FloatArray, collision_radius_m: FloatArray | float
) -> FloatArray:
    """Eq. 17: half-space upper bound ``Phi((R - d) / sigma)`` on the collision probability.

    ``d`` is the mean distance, ``sigma^2 = n^T Sigma_ij n`` the variance along the distance
    direction and ``R = r_i + r_j + eps``. ``sigma = 0`` gives the deterministic limit (1
    when ``d <= R``, else 0); the output is always in [0, 1].
    """
    gap = collision_radius_m - np.asarray(distance_m, dtype=np.float64)
    sig = np.asarray(sigma_m, dtype=np.float64)
    limit = np.where(gap >= 0.0, math.inf, -math.inf)
    # where |gap| / sigma would overflow (sigma 0 included), Phi is 0 or 1 anyway
    z = np.divide(gap, sig, out=limit, where=sig > 1e-300 * np.abs(gap))
    # scipy.special (~26 MiB) only for this bound, which no agent evaluates: an agent's
    # telemetry reads the margin alone (StepDiagnostics.margin_m)
    from scipy.special import ndtr

    p: FloatArray = ndtr(z)
    return p


def planned_pair_margin(
    delta_x_m: FloatArray,
    delta_y_m: FloatArray,
    sxx: FloatArray,
    sxy: FloatArray,
    syy: FloatArray,
    required_m: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. 21 margin of pairs planned ``delta = q_k - q_j`` apart, with eq. 17's inputs:
    ``(d - required_m, d, sigma)``.

    ``delta`` (world frame, like Sigma) has length ``d``; ``sigma^2 = n^T Sigma_jk n`` along
    ``n = delta / d`` (``n = 0``, so ``sigma = 0``, where the planned positions coincide:
    eq. 17's bound is 1 there).
    """
    d = np.hypot(delta_x_m, delta_y_m)
    # n = 0 where the planned positions coincide (d below 1e-300 m, 1/d would overflow)
    inv_d = np.divide(1.0, d, out=np.zeros_like(d), where=d > 1e-300)
    n_x = delta_x_m * inv_d
    n_y = delta_y_m * inv_d
    var = n_x * (sxx * n_x + 2.0 * (sxy * n_y)) + syy * (n_y * n_y)
    sigma = np.sqrt(np.fmax(var, 0.0))
    margin: FloatArray = d - required_m
    return margin, d, sigma
