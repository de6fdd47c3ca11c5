"""The pair constraints of one step: eqs. 12-27 per pair, linearised, projected (eqs. 36-38).

For a pair set (:class:`~swarmform.core.formation.PairSet`) this module builds each pair's
required distance (eq. 12 ``Sigma_jk``, ``lambda_jk``, eq. 21 from
:mod:`swarmform.core.chance`, plus the optional discrepancy margin ``e_j + e_k``), its
tangent half-plane (:mod:`swarmform.core.linearise`) and projects the target scale onto
their intersection (:mod:`swarmform.core.projection`); :class:`PlannedPairs` evaluates the
same pairs at the new parameters for the step's diagnostics.

Exact pair pruning
------------------
With many pairs (``P >= PRUNE_MIN_PAIRS``, the exact backend, ``s != 0``) most half-planes
cannot bind, and building their rows is the dominant cost of an "all"-pairs step. The
projection then runs on a *near* subset and is completed by a check of the others, so
that its result equals the projection onto every row:

1. **Optimality over a superset.** Let ``F`` be the intersection of all half-planes and
   ``F_near ⊇ F`` that of a subset. If ``x* = argmin_{x in F_near} ||x - t||`` lies in
   ``F``, it is also ``argmin_{x in F} ||x - t||`` (optimal over a larger set and feasible
   for the smaller one; the strictly convex objective makes the minimiser unique). If
   ``F_near`` is empty, so is ``F``: an infeasible near set falls back to every row, so the
   least-violating answer is the unpruned one too.
2. **A cheap sufficient check of a far row.** With ``u = s / |s|`` the row of pair
   ``(j, k)`` is ``g(x) = (Gamma s)^T x / ||Delta C s|| >= d_jk`` (linearise.py), ``d_jk``
   its required distance (eq. 21, plus ``e_j + e_k``). That is bounded per agent:
   ``d_jk <= ub_jk = h_j + h_k + eps`` with ``h_m = r_m + xi sqrt(lambda_max(Sigma_m)) + e_m``,
   because ``lambda_max(Sigma_j + Sigma_k) <= lambda_max(Sigma_j) + lambda_max(Sigma_k)``
   (Weyl) and ``sqrt(a + b) <= sqrt(a) + sqrt(b)``. The unit row's slack is
   ``sqrt(q)/||Gamma u|| (g(x) - d_jk)`` and ``sqrt(q)/||Gamma u|| >= 1 / dc_max`` with
   ``dc_max = max(|dc_x|, |dc_y|) = sqrt(lambda_max(Gamma))`` (``||Gamma u||^2 <= dc_max^2
   q``), so when ``g(x) > ub_jk`` the slack is at least ``(g(x) - ub_jk) / dc_max``. Hence
   ``g(x*) - ub_jk > atol dc_max`` (``atol`` the projection's activity tolerance at x*,
   :func:`~swarmform.core.projection.activity_tolerance`) proves the row satisfied *and
   inactive* at x*, exactly as the full projection reports it. Every far row is checked
   at x*; any that fails joins the near set and the projection is repeated (at most
   ``PRUNE_MAX_ROUNDS`` times, then every row is used).
3. **The near set: rows not cleared at the target.** The projection onto the near rows
   only moves the target outwards along them: ``x* - t = sum_k mu_k n_k`` with
   ``mu_k >= 0`` (KKT). Every normal is ``n_k = Gamma_k v_k / ||Gamma_k v_k||`` with
   ``v_k`` either ``u`` or, for a null direction, an axis vector with the sign of ``s`` on
   that axis (+ where ``s`` is 0) (linearise.py), or the zero marker; so ``s_i v_k,i >= 0``
   and, the ``Gamma``'s being diagonal and PSD, for any pair ``b``
   ``(Gamma_b s)^T n_k = sum_i gamma_b,i s_i gamma_k,i v_k,i / ||Gamma_k v_k|| >= 0``.
   Hence ``g_b(x*) >= g_b(t)`` for every pair: a row cleared at the target (step 2's test
   at ``t``) stays cleared at x* up to the tolerance, and the check of step 2 passes on
   the first projection except at the tolerance's edge. Rows with a possible null
   direction (whose half-plane is not ``g >= d``) and ``Gamma = 0`` rows are always near.

The PIQP backend (the reference solver) always sees every row: its interior-point answer
depends on inactive rows at the solver's tolerance, so pruning would not be identical.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from swarmform.core.chance import (
    collision_probability_upper,
    lambda_max,
    pair_covariance,
    planned_pair_margin,
    required_distance_m,
    symmetric_entries,
)
from swarmform.core.formation import PairSet
from swarmform.core.linearise import (
    NULL_DIRECTION_REL,
    is_regular_direction,
    tangent_row,
    tangent_rows,
)
from swarmform.core.projection import (
    activity_tolerance,
    project_exact_rows,
    project_piqp_rows,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

# Up to this many rows are built on Python floats (a numpy call costs ~1 us, more than
# one pair's arithmetic).
SMALL_PAIRS = 12
# Below this many pairs the screening costs more than it saves (bench/step.py: the
# break-even is near N = 40 "all" pairs on a 2-core machine).
PRUNE_MIN_PAIRS = 768
# Re-projections after a far pair failed its check before every row is used.
PRUNE_MAX_ROUNDS = 3
# Relative allowance for rounding in the per-agent bound ub_jk (it is exact in reals).
_BOUND_REL = 1e-9


class ScaleProjection(NamedTuple):
    """Eq. 38 over a whole pair set: the projected scale, ``active`` (P,) rows tight at it,
    ``infeasible``, ``acted`` (the target violated some row), ``rows_used``, the number of
    rows the last projection was given (P without pruning), and ``projections`` solved."""

    scale_x: float
    scale_y: float
    active: BoolArray
    infeasible: bool
    acted: bool
    rows_used: int
    projections: int = 1


def required_distances_m(
    pairs: PairSet,
    covariances_m2: FloatArray,
    clearance_m: float,
    xi: float,
    extra_m: FloatArray | None,
    index: IntArray | None = None,
) -> FloatArray:
    """Eqs. 12 and 21 for the pairs ``index`` of ``pairs`` (all when None), plus the
    discrepancy margin ``e_j + e_k`` when ``extra_m`` (N,) is given."""
    if index is None:
        first, second, radius_sum = pairs.first, pairs.second, pairs.radius_sum_m
    else:
        first, second = pairs.first[index], pairs.second[index]
        radius_sum = pairs.radius_sum_m[index]
    sxx, sxy, syy = pair_covariance(covariances_m2, first, second)
    d = required_distance_m(radius_sum, clearance_m, xi, lambda_max(sxx, sxy, syy))
    if extra_m is not None:
        d = d + (extra_m[first] + extra_m[second])
    return d


def pair_rows(
    pairs: PairSet,
    covariances_m2: FloatArray,
    clearance_m: float,
    xi: float,
    extra_m: FloatArray | None,
    scale: tuple[float, float],
    index: IntArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Tangent half-planes ``(normals (m,2), beta (m,))`` at ``scale`` of the pairs
    ``index`` of ``pairs`` (all when None): eqs. 12, 21 and linearise.py.

    Up to ``SMALL_PAIRS`` rows in the regular case (:func:`is_regular_direction`, no
    ``Gamma = 0``) the same functions run on Python floats, pair by pair; otherwise on
    arrays (:func:`tangent_rows`, which also handles the special inputs).
    """
    sx, sy = scale
    m = int(pairs.first.shape[0] if index is None else index.shape[0])
    if m > SMALL_PAIRS or pairs.has_zero or not is_regular_direction(sx, sy):
        d_req = required_distances_m(pairs, covariances_m2, clearance_m, xi, extra_m, index)
        gamma_xy = pairs.gamma_xy if index is None else pairs.gamma_xy[index]
        return tangent_rows(sx, sy, gamma_xy, d_req)
    rows = (
        pairs.float_rows
        if index is None
        else [pairs.float_rows[p] for p in index.tolist()]
    )
    cov = covariances_m2.reshape(-1, 4).tolist()
    extra = [0.0] * len(cov) if extra_m is None else extra_m.tolist()
    norm_s = math.hypot(sx, sy)
    ux, uy = sx / norm_s, sy / norm_s
    normals: list[tuple[float, float]] = []
    beta: list[float] = []
    for j, k, gx, gy, radius_sum in rows:
        a, b = cov[j], cov[k]  # eq. 12: Sigma_j + Sigma_k
        sxx, sxy, syy = symmetric_entries(a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3])
        d = required_distance_m(radius_sum, clearance_m, xi, lambda_max(sxx, sxy, syy))
        n_x, n_y, b_k = tangent_row(ux, uy, gx, gy, d + (extra[j] + extra[k]))
        normals.append((n_x, n_y))
        beta.append(b_k)
    return np.array(normals).reshape(-1, 2), np.array(beta)


def _project(
    backend: str, target_x: float, target_y: float, normals: FloatArray, beta: FloatArray
) -> tuple[float, float, BoolArray, bool, bool]:
    if backend == "piqp":
        res = project_piqp_rows(target_x, target_y, normals, beta)
    else:
        res = project_exact_rows(target_x, target_y, normals, beta)
    x, y = res.scale.tolist()
    return x, y, res.active, res.infeasible, res.acted


def project_scale(
    pairs: PairSet,
    radii_m: FloatArray,
    covariances_m2: FloatArray,
    clearance_m: float,
    xi: float,
    extra_m: FloatArray | None,
    scale: tuple[float, float],
    target: tuple[float, float],
    backend: Literal["exact", "piqp"] = "exact",
) -> ScaleProjection:
    """Project ``target`` onto the tangent half-planes at ``scale`` of every pair in
    ``pairs`` (eqs. 12-38); exact pair pruning as in the module docstring."""
    sx, sy = scale
    tx, ty = target
    n_pairs = int(pairs.first.shape[0])
    norm_s = math.hypot(sx, sy)
    if backend == "exact" and n_pairs >= PRUNE_MIN_PAIRS and norm_s > 0.0:
        pruned = _project_pruned(
            pairs, radii_m, covariances_m2, clearance_m, xi, extra_m, sx, sy, tx, ty
        )
        if pruned is not None:
            return pruned
    normals, beta = pair_rows(pairs, covariances_m2, clearance_m, xi, extra_m, scale)
    x, y, active, infeasible, acted = _project(backend, tx, ty, normals, beta)
    return ScaleProjection(x, y, active, infeasible, acted, n_pairs)


def _project_pruned(
    pairs: PairSet,
    radii_m: FloatArray,
    cov: FloatArray,
    clearance_m: float,
    xi: float,
    extra_m: FloatArray | None,
    sx: float,
    sy: float,
    tx: float,
    ty: float,
    near: BoolArray | None = None,
) -> ScaleProjection | None:
    """Steps 1-3 of the module docstring; None when every row has to be used. ``near``
    replaces step 3's choice (tests: the result must not depend on it)."""
    flat = cov.reshape(-1, 4)
    lam_m = lambda_max(flat[:, 0], 0.5 * (flat[:, 1] + flat[:, 2]), flat[:, 3])
    h_m = required_distance_m(radii_m, 0.0, xi, lam_m)
    if extra_m is not None:
        h_m = h_m + extra_m
    h_m += 0.5 * clearance_m
    h_m *= 1.0 + _BOUND_REL
    ub = h_m[pairs.first]
    ub += h_m[pairs.second]  # >= d_jk (+ e_j + e_k)
    dist_s = np.sqrt(pairs.gamma_xy @ (sx * sx, sy * sy))  # ||Delta C s||
    dist_dc = dist_s * pairs.dc_max_m

    def clear_at(x: float, y: float, atol: float) -> BoolArray:
        """``g(x) - ub > atol dc_max`` with ``g(x) = (Gamma s)^T x / ||Delta C s||``."""
        cleared: BoolArray = pairs.gamma_xy @ (sx * x, sy * y) > dist_s * ub + atol * dist_dc
        return cleared

    if near is None:
        near = ~clear_at(tx, ty, activity_tolerance(tx, ty, tx, ty))
    norm2 = sx * sx + sy * sy
    if min(sx * sx, sy * sy) <= 1e3 * NULL_DIRECTION_REL * norm2:
        # a near-null direction (linearise.py) is possible: such rows are never left out
        near = near | (dist_s * dist_s <= 1e3 * NULL_DIRECTION_REL * norm2 * pairs.gamma_trace)
    for rounds in range(1, PRUNE_MAX_ROUNDS + 1):
        index = np.flatnonzero(near)
        if index.shape[0] * 2 > pairs.first.shape[0]:
            return None  # most rows are near: the screening does not pay
        normals, beta = pair_rows(pairs, cov, clearance_m, xi, extra_m, (sx, sy), index)
        x, y, active_near, infeasible, acted = _project("exact", tx, ty, normals, beta)
        if infeasible:
            return None
        passed = clear_at(x, y, activity_tolerance(tx, ty, x, y))
        passed |= near
        if passed.all():
            active = np.zeros(pairs.first.shape[0], dtype=bool)
            active[index] = active_near
            return ScaleProjection(x, y, active, False, acted, int(index.shape[0]), rounds)
        near = ~passed | near
    return None


class PlannedPairs(NamedTuple):
    """A pair set planned at new parameters ``(phi, s_x, s_y)`` (diagnostics, eqs. 17, 21).

    ``delta_jk = R(phi) diag(dc) s`` in the world frame (Sigma is in the world frame);
    :meth:`margin` returns each pair's planned distance minus
    ``r_j + r_k + eps + xi sqrt(lambda_jk)`` with the distance and sigma that :meth:`bound`
    turns into the eq. 17 bound, evaluated only by a caller that reads it (an agent's
    telemetry does not). Holds its own copy of the covariances so that it can be evaluated
    after the caller reused its arrays.
    """

    pairs: PairSet
    covariances_m2: FloatArray
    clearance_m: float
    xi: float
    phi_rad: float
    scale_x: float
    scale_y: float

    def margin(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:func:`~swarmform.core.chance.planned_pair_margin`: ``(margin, d, sigma)``."""
        p = self.pairs
        sxx, sxy, syy = pair_covariance(self.covariances_m2, p.first, p.second)
        required = required_distance_m(
            p.radius_sum_m, self.clearance_m, self.xi, lambda_max(sxx, sxy, syy)
        )
        cos_p, sin_p = math.cos(self.phi_rad), math.sin(self.phi_rad)
        dxs = p.dc_x_m * self.scale_x
        dys = p.dc_y_m * self.scale_y
        return planned_pair_margin(
            cos_p * dxs - sin_p * dys, sin_p * dxs + cos_p * dys, sxx, sxy, syy, required
        )

    def bound(self, distance_m: FloatArray, sigma_m: FloatArray) -> FloatArray:
        """Eq. 17 bound from :meth:`margin`'s ``d`` and ``sigma``."""
        return collision_probability_upper(
            distance_m, sigma_m, self.pairs.radius_sum_m + self.clearance_m
        )
