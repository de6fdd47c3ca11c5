"""Projection of the scale onto the linearised constraint set (paper eqs. 36-38).

``min ||s - s_target||^2  s.t.  n_k^T s >= beta_k`` (2 variables, m half-planes).

Two interchangeable backends with the same result type:

- :func:`project_exact`: the Goldfarb-Idnani dual active-set method specialised to
  ``H = I`` in two dimensions. Start at the unconstrained minimum ``s_target``; repeatedly
  add the most violated constraint (normalised rows), taking partial steps that drop an
  active constraint whose multiplier would turn negative. At most two constraints are
  active (the normals live in R^2). Each outer iteration costs one O(m) vectorised slack
  evaluation; the method is finite and exact up to floating point. It detects primal
  infeasibility when a violated constraint's normal is a non-positive combination of the
  active normals (no multiplier can grow).
- :func:`project_piqp`: the same QP solved by PIQP's dense interior-point solver.

Infeasible constraint sets are never handled silently: ``infeasible=True`` is reported and
the scale returned is the *least violating* one: first the smallest achievable maximum
violation ``tau* = min_s max_k (beta_k - n_k^T s)`` (a 3-variable LP, PIQP: no
scipy in an agent process, whose first infeasible tick would otherwise import it), then
the point closest to ``s_target`` that violates no row by more than ``tau*`` and satisfies
every row that does not bind the min-max optimum (an exact projection onto the set where
only the rows with a non-zero LP dual are relaxed by ``tau*``; if that is empty, all rows
are relaxed). Zero rows (the ``Gamma = 0`` marker of
:mod:`swarmform.core.linearise`) cannot be influenced by ``s`` and are left out of that
choice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Slack tolerance (scale units, relative to the magnitude of the problem).
FEAS_TOL_REL = 1e-11
# Normals whose null-space component has squared norm below this are "dependent".
DEPENDENT_TOL = 1e-20
# Multiplier ratio tests ignore r_j below this.
RATIO_TOL = 1e-14
ACTIVE_TOL_REL = 1e-9
# An LP dual above this marks a row binding the min-max optimum (the duals sum to 1).
BINDING_DUAL = 1e-9
# Up to this many rows the slack evaluation runs on Python floats (numpy call overhead).
SMALL_M = 16


class ProjectionResult(NamedTuple):
    """Outcome of one scale projection (eq. 38). (A NamedTuple: immutable and ~1 us
    cheaper to build than a frozen dataclass, which matters at ~5 us per projection.)

    ``scale``: (2,) projected scale; ``multipliers``: (m,) KKT multipliers (>= 0, zero for
    inactive rows; zeros throughout when infeasible); ``active``: (m,) rows tight at
    ``scale``; ``infeasible``: the constraint set is empty (``scale`` is then the least
    violating choice); ``acted``: ``scale`` differs from the target; ``iterations``.
    """

    scale: FloatArray
    multipliers: FloatArray
    active: BoolArray
    infeasible: bool
    acted: bool
    iterations: int


def _tolerance(target_x: float, target_y: float, beta: FloatArray) -> float:
    """Absolute slack tolerance for a problem of this magnitude (fallback paths)."""
    scale = 1.0 + abs(target_x) + abs(target_y)
    if beta.size:
        scale += float(np.max(np.abs(beta)))
    return FEAS_TOL_REL * scale


def activity_tolerance(target_x: float, target_y: float, x: float, y: float) -> float:
    """Slack at or below which a row counts as active at the optimum ``(x, y)`` returned by
    :func:`project_exact_rows` for ``target`` (the solver's final feasibility tolerance, at
    least ``ACTIVE_TOL_REL`` relative to ``|x|``)."""
    tol = FEAS_TOL_REL * (1.0 + abs(target_x) + abs(target_y) + abs(x) + abs(y))
    return max(tol, ACTIVE_TOL_REL * (1.0 + abs(x) + abs(y)))


def _active_from_slack(slack: FloatArray, x: float, y: float, tol: float) -> BoolArray:
    """Rows whose slack is within the activity tolerance at (x, y)."""
    active: BoolArray = np.abs(slack) <= max(tol, ACTIVE_TOL_REL * (1.0 + abs(x) + abs(y)))
    return active


def _gi_solve(
    target_x: float,
    target_y: float,
    normals: FloatArray,
    beta: FloatArray,
    max_iter: int,
) -> tuple[float, float, list[tuple[int, float]], str, int, FloatArray | list[float], float]:
    """Goldfarb-Idnani with H = I in 2-D on unit-normal rows.

    Returns ``(x, y, active [(row, multiplier)], status, iterations, slack, tol)`` with
    status one of ``"optimal"``, ``"infeasible"``, ``"max_iter"``; ``slack`` is the last
    evaluated ``normals @ (x, y) - beta`` (exact at the returned point when optimal) and
    ``tol`` the feasibility tolerance used, relative to ``|target| + |x|`` (for an active
    unit row ``|beta_k| <= |x|``, so this is relative to the problem's magnitude).

    At most two constraints are active in R^2, so the active set is held in two scalar
    slots (row, multiplier, normal) rather than matrices.
    """
    x = target_x
    y = target_y
    na = 0  # number of active constraints (0, 1, 2)
    k1 = k2 = -1
    u1 = u2 = 0.0
    a1x = a1y = a2x = a2y = 0.0
    iterations = 0
    base_scale = 1.0 + abs(target_x) + abs(target_y)
    tol = FEAS_TOL_REL * base_scale
    m = int(beta.shape[0])
    small = m <= SMALL_M
    rows: list[list[float]] = normals.tolist() if small else []
    beta_l: list[float] = beta.tolist() if small else []
    slack: FloatArray | list[float] = beta
    status = "max_iter"
    while iterations < max_iter:
        iterations += 1
        tol = FEAS_TOL_REL * (base_scale + abs(x) + abs(y))
        if small:
            # a handful of rows: plain Python beats numpy's per-call overhead
            p = 0
            s_min = math.inf
            slack_l = []
            for k in range(m):
                nx, ny = rows[k]
                sk = nx * x + ny * y - beta_l[k]
                slack_l.append(sk)
                if sk < s_min:
                    s_min = sk
                    p = k
            px, py = rows[p]
            bp = beta_l[p]
        else:
            slack = np.dot(normals, (x, y))
            slack -= beta
            p = int(slack.argmin())
            s_min = float(slack[p])
            px, py = normals[p].tolist()
            bp = float(beta[p])
        if not s_min < -tol:
            slack = slack_l if small else slack
            status = "optimal"
            break
        u_p = 0.0
        added = False
        while iterations < max_iter:
            iterations += 1
            # Step direction z (component of n_p orthogonal to the active normals) and
            # r = N^+ n_p (how the active multipliers must change).
            r1 = r2 = 0.0
            if na == 0:
                zx, zy = px, py
            elif na == 1:
                r1 = a1x * px + a1y * py
                zx = px - r1 * a1x
                zy = py - r1 * a1y
                if zx * zx + zy * zy <= DEPENDENT_TOL:
                    zx = zy = 0.0
            else:
                det = a1x * a2y - a2x * a1y
                r1 = (px * a2y - a2x * py) / det
                r2 = (a1x * py - px * a1y) / det
                zx = zy = 0.0
            # partial step bound: first active multiplier to reach zero
            t1 = math.inf
            drop = 0
            if na >= 1 and r1 > RATIO_TOL:
                t1 = u1 / r1
                drop = 1
            if na == 2 and r2 > RATIO_TOL and u2 / r2 < t1:
                t1 = u2 / r2
                drop = 2
            zz = zx * zx + zy * zy
            if zz == 0.0:
                if drop == 0:
                    status = "infeasible"
                    break
                t = t1  # pure dual step: shift weight from the dropped constraint to p
            else:
                t2 = -(px * x + py * y - bp) / zz
                t = t2 if t2 <= t1 else t1
                x += t * zx
                y += t * zy
                added = t2 <= t1
            u1 -= t * r1
            u2 -= t * r2
            u_p += t
            if added:
                if na == 0:
                    k1, u1, a1x, a1y = p, u_p, px, py
                else:
                    k2, u2, a2x, a2y = p, u_p, px, py
                na += 1
                break
            if drop == 1:  # remove slot 1, shift slot 2 down
                k1, u1, a1x, a1y = k2, u2, a2x, a2y
            na -= 1
            u2 = 0.0
        if status == "infeasible" or not added:
            break
    act: list[tuple[int, float]] = []
    if na >= 1:
        act.append((k1, u1))
    if na == 2:
        act.append((k2, u2))
    return x, y, act, status, iterations, slack, tol


def _piqp_solver() -> Any:
    """A PIQP dense solver with the tight tolerances both PIQP uses here need."""
    import piqp

    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    solver.settings.eps_abs = 1e-12
    solver.settings.eps_rel = 1e-14
    solver.settings.max_iter = 500
    return solver


def _least_violating(
    target_x: float, target_y: float, normals: FloatArray, beta: FloatArray
) -> tuple[float, float]:
    """Least-violating scale for an infeasible set (see module docstring)."""
    import piqp

    usable = (normals[:, 0] != 0.0) | (normals[:, 1] != 0.0)
    if not np.any(usable):
        return target_x, target_y
    un, ub = normals[usable], beta[usable]
    # variables (s_x, s_y, tau): minimise tau s.t. -n^T s - tau <= -beta, tau >= 0
    m = ub.shape[0]
    solver = _piqp_solver()
    solver.setup(
        P=np.asfortranarray(np.zeros((3, 3))),
        c=np.array([0.0, 0.0, 1.0]),
        G=np.asfortranarray(np.column_stack([-un, -np.ones(m)])),
        h_u=np.ascontiguousarray(-ub),
        x_l=np.array([-np.inf, -np.inf, 0.0]),
    )
    if solver.solve() != piqp.PIQP_SOLVED:
        return target_x, target_y
    lp = np.asarray(solver.result.x, dtype=np.float64)
    if not np.all(np.isfinite(lp)):
        return target_x, target_y
    tau = float(lp[2])
    margin = _tolerance(target_x, target_y, ub)
    # Relax only the rows that bind the min-max optimum (non-zero LP duals; they sum to 1)
    # so that rows which can be satisfied stay satisfied; if that is still empty (degenerate
    # duals), relax every row by tau.
    binding = np.asarray(solver.result.z_u, dtype=np.float64) > BINDING_DUAL
    for relax_rows in (binding, np.ones(m, dtype=bool)):
        relaxed = np.where(relax_rows, ub - tau - margin, ub)
        x, y, _, status, *_ = _gi_solve(target_x, target_y, un, relaxed, 64 + 4 * m)
        if status == "optimal" and math.isfinite(x) and math.isfinite(y):
            return x, y
    return float(lp[0]), float(lp[1])


def _finish(
    target_x: float,
    target_y: float,
    normals: FloatArray,
    beta: FloatArray,
    x: float,
    y: float,
    multipliers: FloatArray,
    iterations: int,
    tol: float,
    check_feasible: bool,
) -> ProjectionResult:
    """Assemble the result; ``check_feasible`` re-checks the residual (fallback paths)."""
    slack = np.dot(normals.reshape(-1, 2), (x, y)) - beta
    infeasible = bool(check_feasible and beta.shape[0] and float(slack.min()) < -10.0 * tol)
    acted = abs(x - target_x) + abs(y - target_y) > tol
    return ProjectionResult(
        scale=np.array([x, y]),
        multipliers=multipliers,
        active=_active_from_slack(slack, x, y, tol),
        infeasible=infeasible,
        acted=acted,
        iterations=iterations,
    )


def _as_rows(
    normals: FloatArray, beta: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normalise the non-zero rows of (m,2) ``normals`` to unit length (beta alike).

    Also returns the (safe, non-zero) row norms used, to map multipliers back.
    """
    a = np.asarray(normals, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(beta, dtype=np.float64).reshape(-1)
    norm = np.hypot(a[:, 0], a[:, 1])
    safe = np.where(norm > 0.0, norm, 1.0)
    return np.ascontiguousarray(a / safe[:, None]), b / safe, safe


def _rescale(res: ProjectionResult, row_norm: FloatArray) -> ProjectionResult:
    """Multipliers of unit rows ``n = a/|a|`` are ``|a|`` times those of the raw rows."""
    return ProjectionResult(
        scale=res.scale,
        multipliers=res.multipliers / row_norm,
        active=res.active,
        infeasible=res.infeasible,
        acted=res.acted,
        iterations=res.iterations,
    )


def _on_raw_rows(
    solve_rows: Callable[[float, float, FloatArray, FloatArray], ProjectionResult],
    target: FloatArray,
    normals: FloatArray,
    beta: FloatArray,
) -> ProjectionResult:
    """``solve_rows`` on the normalised rows, multipliers mapped back to the rows given."""
    unit, b, norm = _as_rows(normals, beta)
    return _rescale(solve_rows(float(target[0]), float(target[1]), unit, b), norm)


def project_exact(
    target: FloatArray, normals: FloatArray, beta: FloatArray
) -> ProjectionResult:
    """Eq. 38 exactly: ``argmin ||s - target||^2 s.t. normals @ s >= beta``.

    ``normals`` (m,2) need not be unit (rows are normalised internally; zero rows are
    feasible iff ``beta <= 0``). Goldfarb-Idnani dual active set, see module docstring.
    Multipliers refer to the rows as given.
    """
    return _on_raw_rows(project_exact_rows, target, normals, beta)


def project_exact_rows(
    target_x: float, target_y: float, normals: FloatArray, beta: FloatArray
) -> ProjectionResult:
    """:func:`project_exact` on C-contiguous unit-normal rows (m,2) (hot path)."""
    m = int(beta.shape[0])
    if m == 0:
        return _finish(target_x, target_y, normals, beta, target_x, target_y,
                       np.zeros(0), 0, FEAS_TOL_REL, False)
    x, y, act, status, iterations, slack, tol = _gi_solve(
        target_x, target_y, normals, beta, 64 + 4 * m
    )
    if status == "optimal" and math.isfinite(x) and math.isfinite(y):
        # slack was evaluated at (x, y) by the final optimality check (all >= -tol)
        atol = activity_tolerance(target_x, target_y, x, y)
        if isinstance(slack, list):
            mult_l = [0.0] * m
            for k, u in act:
                mult_l[k] = max(u, 0.0)
            multipliers = np.array(mult_l)
            active = np.array([sk <= atol for sk in slack])
        else:
            multipliers = np.zeros(m)
            for k, u in act:
                multipliers[k] = max(u, 0.0)
            active = slack <= atol
        return ProjectionResult(np.array([x, y]), multipliers, active, False, iterations > 1,
                                iterations)
    multipliers = np.zeros(m)
    tol = _tolerance(target_x, target_y, beta)
    lx, ly = _least_violating(target_x, target_y, normals, beta)
    return _finish(target_x, target_y, normals, beta, lx, ly, multipliers, iterations,
                   tol, True)


def project_piqp(
    target: FloatArray, normals: FloatArray, beta: FloatArray
) -> ProjectionResult:
    """Eq. 38 with PIQP's dense interior-point solver (same contract as project_exact)."""
    return _on_raw_rows(project_piqp_rows, target, normals, beta)


def project_piqp_rows(
    target_x: float, target_y: float, normals: FloatArray, beta: FloatArray
) -> ProjectionResult:
    """:func:`project_piqp` on unit-normal rows (m,2) (hot path).

    A feasible target is returned directly (as the exact backend does); otherwise PIQP
    solves the QP with tight tolerances; a non-solved status goes to the least-violating
    fallback, whose residual decides ``infeasible``.
    """
    import piqp

    m = int(beta.shape[0])
    tol = _tolerance(target_x, target_y, beta)
    if m == 0 or bool(np.min(np.dot(normals, (target_x, target_y)) - beta) >= -tol):
        return _finish(target_x, target_y, normals, beta, target_x, target_y,
                       np.zeros(m), 0, tol, False)
    solver = _piqp_solver()
    solver.setup(
        P=np.asfortranarray(np.eye(2)),
        c=np.array([-target_x, -target_y]),
        G=np.asfortranarray(normals),
        h_l=np.ascontiguousarray(beta),
        h_u=np.full(m, np.inf),
    )
    status = solver.solve()
    iterations = int(solver.result.info.iter)
    if status == piqp.PIQP_SOLVED:
        x, y = (float(v) for v in solver.result.x)
        multipliers = np.maximum(np.asarray(solver.result.z_l, dtype=np.float64), 0.0)
        if math.isfinite(x) and math.isfinite(y):
            return _finish(target_x, target_y, normals, beta, x, y, multipliers,
                           iterations, tol, False)
    lx, ly = _least_violating(target_x, target_y, normals, beta)
    return _finish(target_x, target_y, normals, beta, lx, ly, np.zeros(m), iterations,
                   tol, True)
