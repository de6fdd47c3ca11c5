"""Last-line separation guard in reference space (issue 9), independent of consensus.

The chance-constrained projection (eqs. 25-38) keeps the *planned* pairs apart only while
every copy of eta agrees. This guard runs after the step, on the reference about to be sent,
and uses nothing but what each neighbour reports about itself: the reference it sent to
its vehicle (``rho_j``, ``AgentState.reference_m``), its position estimate ``mu_j`` with
covariance ``Sigma_j`` and the age ``a_j`` of that report. A copy of eta dragged by a
hostile or broken member cannot move those, so the guard holds whatever consensus does.

Rows (half-planes ``n^T x >= beta`` on the new reference ``x``; ``P`` is the own reference in
force, ``R_ij = r_i + r_j + eps`` the physical eps-zone of the pair, eq. 11):

1. **Cooperative buffered half-plane** against every neighbour that follows the formation,
   in reference space. As in buffered Voronoi cells (Zhou, Wang, Bandyopadhyay & Schwager,
   "Fast, on-line collision avoidance for dynamic vehicles using buffered Voronoi cells",
   RA-L 2017), each robot takes half the separation: ``x`` stays at least
   ``R_ij / 2 + e_j`` on its own side of the bisector of ``P`` and ``rho_j``.
   ``e_j = v_max (a_j - dt/2)`` once ``a_j > 1.5 dt`` (ticks of j that this agent has not
   seen; each moves j's reference at most ``v_max dt``, :mod:`swarmform.core.limits`),
   else 0.
2. **Contact zone of the vehicle** of every neighbour: ``x`` outside the disc around
   ``mu_j`` of radius ``r_i + r_j + xi sqrt(lambda_max(Sigma_i + Sigma_j)) + v_max a_j``
   (eq. 21 with the clearance left out, plus j's reach since the report; B-UAVC, Zhu &
   Alonso-Mora, "B-UAVC: Buffered uncertainty-aware Voronoi cells for probabilistic
   multi-robot collision avoidance", Autonomous Robots 2021, for the chance term), as the
   tangent half-plane facing ``P``. It catches a vehicle that is not where its reference
   says (a failsafe, a stuck vehicle).
3. **Full zone of a neighbour that does not follow the formation** (lost, unhealthy: it
   does not run this guard, so this agent takes the whole separation, unilaterally):
   radius ``R_ij + xi sqrt(lambda_max(Sigma_i + Sigma_j)) + v_max a_j`` around ``mu_j``.
4. **Obstacles**: outside eq. 45's enlarged obstacle ``r_o + r_i + eps_obs +
   xi sqrt(lambda_max(Sigma_i))`` (tangent half-plane facing ``P``), so that a correction
   never pushes the reference into an obstacle: where the rows leave no room, it holds.

If ``x`` satisfies every row the guard does nothing. Otherwise it acts: ``x`` is projected
onto the intersection (:func:`swarmform.core.projection.project_exact_rows`); if that is
empty, the reference holds at ``P``. Either way the move from ``P`` is then clipped to
``v_max dt`` (the speed limit holds for the reference actually sent).

Reach. The step limits the motion of the *slot* of eta (eqs. 39-40), which is ``P`` only
while the references sent are the slots: after a guard correction or a hold the next
proposal is up to a tick's correction away from ``P``. So before any row is tested a proposal
beyond ``v_max dt`` from ``P`` is moved back onto that disc (counted as the guard acting);
in clean runs the reference sent is the slot and this never happens.

Why rows 1 keep the pair out of the eps-zone. Invariant: the references in force are at
least ``R_ij`` apart. When i switches from ``P`` to ``x`` while j's reference in force is
``y``, and i holds ``rho_j = y``: ``x`` is ``>= R/2`` beyond the bisector of ``(P, y)`` and
``y`` is ``||P - y||/2 >= R/2`` on the other side, so ``||x - y|| >= R``. When j then
switches to ``y'`` with anchors ``(y, x)``, the same argument applies; with anchors
``(y, P)`` (``x`` not yet received) the bisector is the one i used, so again
``||x - y'|| >= R``. The case not covered (i holds ``y``'s predecessor while j chose ``y``
against ``P``'s predecessor) needs a one-way latency above ``dt/2`` on both links; larger
ages are covered by ``e_j``. Vehicles that track their references (the controller's premise)
then keep the physical pair out of ``eps`` up to their tracking error.

Why the guard cannot act in clean conditions. The threshold is the physical eps-zone,
not the planner's bound ``D_ij = R_ij + xi sqrt(lambda_ij)`` (eq. 21): a test at ``D_ij``
would fire whenever the planner holds a pair at its bound while the pair moves, and a test
of the reference against reported *positions* at ``R_ij`` would fire too, because a
vehicle's position lags its reference (measured in the corridor scenario: reference vs a
neighbour's reported position down to ``D - 0.48`` m and ``R - 0.04`` m). Against reported
*references* the lag cancels. Row 1's slack at the planner's reference is
``||P - rho_j||/2 + n^T (x - P) - R/2 - e_j >= (D_ij - tol)/2 - v_max dt - R/2 - e_j``
(the previous references kept the bound, the true speed limit bounds ``||x - P||``), i.e.
at least ``xi sqrt(lambda_ij)/2 - v_max dt - tol/2`` for data at most 1.5 ticks old:
non-negative whenever ``xi sqrt(lambda_min) >= 2 v_max dt + tol`` (:func:`quiet_condition`;
0.4197 m >= 0.4 m for sigma = 0.1 m, v_max = 2 m/s, dt = 0.1 s, the shipped scenarios).
Row 2's slack at the planner's reference is at least the clearance ``eps`` minus the
vehicle's lag, the noise and ``v_max a_j`` (metres to spare with eps = 3 m). Row 3 needs a
lost or unhealthy neighbour, which clean runs do not have. Row 4's slack is eq. 45's
``rho``, which the obstacle repulsion keeps at metres in clean runs (>= 1.9 m in the
shipped scenarios).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from swarmform.core.chance import lambda_max, pair_covariance, required_distance_m
from swarmform.core.limits import DISPLACEMENT_REL_TOL
from swarmform.core.projection import project_exact_rows
from swarmform.core.real import Real, floats

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

SLACK_TOL_M = 1e-9
"""A row counts as satisfied down to this slack (rounding of the bisector construction)."""


class GuardParams(NamedTuple):
    """``dt_s`` and ``v_max_m_s`` of the controller, ``clearance_m`` eps (eq. 11), ``xi``,
    ``obstacle_clearance_m`` eps_obs (eq. 45)."""

    dt_s: float
    v_max_m_s: float
    clearance_m: float
    xi: float
    obstacle_clearance_m: float = 0.0


REFERENCE = slice(0, 2)
POSITION = slice(2, 4)
COVARIANCE = slice(4, 8)
RADIUS = 8
AGE = 9
ALONE = 10
COLUMNS = 11
"""Columns of :attr:`Neighbours.table`: ``rho_j`` (x, y), ``mu_j`` (x, y), ``Sigma_j``
(xx, xy, yx, yy), ``r_j``, ``a_j``, and 1.0 for a neighbour that does not follow the
formation (lost, unhealthy: it does not run this guard, row 3) or 0.0 for one that does
(rows 1 + 2)."""


class Neighbours(NamedTuple):
    """What K neighbours last reported about themselves, one row of ``table`` each (columns
    above). One array rather than six, because the guard runs every tick on every agent and a
    numpy call costs about a microsecond whatever its size: the node keeps its neighbour table
    in this layout and hands the rows over with one index, and the quick check reads a row
    whole."""

    table: FloatArray  # (K, COLUMNS)

    @classmethod
    def of(
        cls,
        reference_m: FloatArray,
        position_m: FloatArray,
        covariance_m2: FloatArray,
        radius_m: FloatArray,
        age_s: FloatArray,
        following: BoolArray,
    ) -> Neighbours:
        """From (K,2) ``rho_j``, (K,2) ``mu_j``, (K,2,2) ``Sigma_j``, (K,) ``r_j`` and ``a_j``."""
        table = np.empty((radius_m.shape[0], COLUMNS))
        table[:, REFERENCE] = reference_m
        table[:, POSITION] = position_m
        table[:, COVARIANCE] = covariance_m2.reshape(-1, 4)
        table[:, RADIUS] = radius_m
        table[:, AGE] = age_s
        table[:, ALONE] = np.where(following, 0.0, 1.0)
        return cls(table)

    @property
    def reference_m(self) -> FloatArray:
        """(K,2) ``rho_j``, the reference each sent to its vehicle."""
        return self.table[:, REFERENCE]

    @property
    def position_m(self) -> FloatArray:
        """(K,2) ``mu_j``, its position estimate."""
        return self.table[:, POSITION]

    @property
    def covariance_m2(self) -> FloatArray:
        """(K,2,2) ``Sigma_j`` as reported."""
        return self.table[:, COVARIANCE].reshape(-1, 2, 2)

    @property
    def radius_m(self) -> FloatArray:
        """(K,) ``r_j``."""
        return self.table[:, RADIUS]

    @property
    def age_s(self) -> FloatArray:
        """(K,) ``a_j``, since the tick the report was computed at."""
        return self.table[:, AGE]

    @property
    def following(self) -> BoolArray:
        """(K,) runs this guard and follows the formation (rows 1 + 2; else row 3)."""
        out: BoolArray = self.table[:, ALONE] == 0.0
        return out


class GuardResult(NamedTuple):
    """The reference to send; ``acted``: it differs from the proposal; ``held``: the rows had
    no common point and the reference stayed at ``P``; ``violated``: (K,) neighbours whose
    rows the proposal violated; ``min_slack_m``: the smallest row slack at the proposal
    (+inf when :func:`provably_clear` settled it without building the rows)."""

    reference_m: FloatArray
    acted: bool
    held: bool
    violated: BoolArray
    min_slack_m: float


def unseen_motion_m(age_s: Real, dt_s: float, v_max_m_s: float) -> Real:
    """``e_j`` of row 1: 0 up to 1.5 ticks of age, then ``v_max (a_j - dt/2)``; floats or
    arrays (:mod:`swarmform.core.real`)."""
    if isinstance(age_s, np.ndarray):
        out: Real = np.where(age_s > 1.5 * dt_s, v_max_m_s * (age_s - 0.5 * dt_s), 0.0)
        return out
    return v_max_m_s * (age_s - 0.5 * dt_s) if age_s > 1.5 * dt_s else 0.0


def quiet_condition(min_chance_term_m: float, params: GuardParams, tol_m: float = 1e-6) -> bool:
    """The module docstring's sufficient condition for row 1 never to act on a planner that
    keeps its bound: ``xi sqrt(lambda_min) >= 2 v_max dt + tol``."""
    return min_chance_term_m >= 2.0 * params.v_max_m_s * params.dt_s + tol_m


def _unit(dx: FloatArray, dy: FloatArray, fx: FloatArray, fy: FloatArray) -> FloatArray:
    """Unit vectors of ``(dx, dy)``; where that vanishes, of the fallback ``(fx, fy)``; where
    both vanish, +x (a deterministic choice for coincident points)."""
    d = np.hypot(dx, dy)
    f = np.hypot(fx, fy)
    use = d > 0.0
    ux = np.where(use, dx, np.where(f > 0.0, fx, 1.0))
    uy = np.where(use, dy, np.where(f > 0.0, fy, 0.0))
    norm = np.hypot(ux, uy)
    return np.column_stack([ux / norm, uy / norm])


def guard_rows(
    anchor_m: FloatArray,
    proposed_m: FloatArray,
    own_radius_m: float,
    own_covariance_m2: FloatArray,
    nb: Neighbours,
    params: GuardParams,
    obstacles_m: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, IntArray]:
    """The half-planes of the module docstring: ``(normals (m,2), beta (m,), owner (m,))``,
    ``owner`` the neighbour index of each row (-1 for obstacle rows); ``anchor_m`` is ``P``."""
    k = int(nb.table.shape[0])
    px, py = float(anchor_m[0]), float(anchor_m[1])
    fx = float(proposed_m[0])
    fy = float(proposed_m[1])
    rows_n: list[FloatArray] = []
    rows_b: list[FloatArray] = []
    owners: list[IntArray] = []
    if obstacles_m is not None and obstacles_m.shape[0]:
        # row 4: eq. 45's enlarged obstacle, so that a correction never pushes into one
        o = obstacles_m
        c = own_covariance_m2
        lam_i = lambda_max(float(c[0, 0]), 0.5 * float(c[0, 1] + c[1, 0]), float(c[1, 1]))
        inflation = required_distance_m(own_radius_m, params.obstacle_clearance_m, params.xi, lam_i)
        n4 = _unit(px - o[:, 0], py - o[:, 1], fx - o[:, 0], fy - o[:, 1])
        rows_n.append(n4)
        rows_b.append(n4[:, 0] * o[:, 0] + n4[:, 1] * o[:, 1] + o[:, 2] + inflation)
        owners.append(np.full(o.shape[0], -1, dtype=np.intp))
    if k == 0:
        if not rows_n:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.intp)
        return np.ascontiguousarray(rows_n[0]), rows_b[0], owners[0]
    covs = np.concatenate([nb.covariance_m2, own_covariance_m2[None, :, :]])
    own = np.full(k, k, dtype=np.intp)
    sxx, sxy, syy = pair_covariance(covs, own, np.arange(k))
    lam = lambda_max(sxx, sxy, syy)
    radius_sum = own_radius_m + nb.radius_m
    reach = params.v_max_m_s * nb.age_s
    follow = np.flatnonzero(nb.following)
    if follow.shape[0]:
        rho = nb.reference_m[follow]
        n1 = _unit(px - rho[:, 0], py - rho[:, 1], fx - rho[:, 0], fy - rho[:, 1])
        mid_x = 0.5 * (px + rho[:, 0])
        mid_y = 0.5 * (py + rho[:, 1])
        half = 0.5 * (radius_sum[follow] + params.clearance_m)
        e = unseen_motion_m(nb.age_s[follow], params.dt_s, params.v_max_m_s)
        rows_n.append(n1)
        rows_b.append(n1[:, 0] * mid_x + n1[:, 1] * mid_y + half + e)
        owners.append(follow)
    mu = nb.position_m
    n2 = _unit(px - mu[:, 0], py - mu[:, 1], fx - mu[:, 0], fy - mu[:, 1])
    clearance = np.where(nb.following, 0.0, params.clearance_m)
    radius = required_distance_m(radius_sum, 0.0, params.xi, lam) + clearance + reach
    rows_n.append(n2)
    rows_b.append(n2[:, 0] * mu[:, 0] + n2[:, 1] * mu[:, 1] + radius)
    owners.append(np.arange(k, dtype=np.intp))
    normals = np.ascontiguousarray(np.concatenate(rows_n))
    return normals, np.concatenate(rows_b), np.concatenate(owners)


SMALL_ROWS = 24
"""Up to this many neighbours (or obstacles) the quick check runs on Python floats alone."""


def provably_clear(
    anchor_m: FloatArray,
    proposed_m: FloatArray,
    own_radius_m: float,
    own_covariance_m2: FloatArray,
    nb: Neighbours,
    params: GuardParams,
    obstacles_m: FloatArray | None,
) -> bool:
    """A cheap sufficient test that no row is violated at the proposal: each row's slack is
    at least its value at ``P`` minus ``||x - P||`` (rows are unit-normal half-planes whose
    normal points from the other party towards ``P``, so ``n^T (P - q) = ||P - q||``).

    Beyond :data:`SMALL_ROWS` neighbours, one vectorised bound first sets aside those that
    cannot be near (most of a large swarm); the rest are tested one by one on floats, a
    neighbour's zone first with ``lambda_max(Sigma_i + Sigma_j)`` bounded by the trace (the
    covariances are positive definite: the codec, the configuration and the vehicle adapters
    refuse any other where they enter)."""
    px, py = floats(anchor_m)
    qx, qy = floats(proposed_m)
    moved = math.hypot(qx - px, qy - py)
    i_xx, c_xy, c_yx, i_yy = floats(own_covariance_m2.ravel())
    i_xy = 0.5 * (c_xy + c_yx)
    eps, xi, v, dt = params.clearance_m, params.xi, params.v_max_m_s, params.dt_s
    if obstacles_m is not None and obstacles_m.shape[0]:
        inflation = required_distance_m(
            own_radius_m, params.obstacle_clearance_m, xi, lambda_max(i_xx, i_xy, i_yy)
        )
        if obstacles_m.shape[0] <= SMALL_ROWS:
            for ox, oy, orad in obstacles_m.tolist():
                if math.hypot(px - ox, py - oy) - moved < orad + inflation:
                    return False
        else:
            o = obstacles_m
            gap_o = np.hypot(px - o[:, 0], py - o[:, 1]) - o[:, 2]
            if float(gap_o.min()) - moved < inflation:
                return False
    table = nb.table
    if table.shape[0] == 0:
        return True
    if table.shape[0] <= SMALL_ROWS:
        rows = table.tolist()
    else:
        idx = _maybe_near(px, py, moved, own_radius_m, i_xx + i_yy, nb, params)
        if idx.shape[0] == 0:
            return True
        rows = table[idx].tolist()
    r_i = own_radius_m
    for rx, ry, mx, my, cxx, cxy, cyx, cyy, r_j, a_j, alone_j in rows:
        if not alone_j:
            gap = math.hypot(px - rx, py - ry)
            if 0.5 * gap - moved < 0.5 * (r_i + r_j + eps) + unseen_motion_m(a_j, dt, v):
                return False
        gap = math.hypot(px - mx, py - my) - moved
        clearance = eps if alone_j else 0.0
        trace = max(i_xx + i_yy + cxx + cyy, 0.0)
        if gap - v * a_j - (r_i + r_j + clearance) > xi * math.sqrt(trace):
            continue  # clear even with lambda_max at its bound, the trace
        lam = lambda_max(i_xx + cxx, i_xy + 0.5 * (cxy + cyx), i_yy + cyy)
        if gap < required_distance_m(r_i + r_j, clearance, xi, lam) + v * a_j:
            return False
    return True


def _maybe_near(
    px: float,
    py: float,
    moved_m: float,
    own_radius_m: float,
    own_trace_m2: float,
    nb: Neighbours,
    params: GuardParams,
) -> IntArray:
    """Rows of :func:`provably_clear` that one bound for all neighbours cannot clear: the
    largest radius, age and covariance entries of the table stand in for every row's
    (``lambda_max <= trace`` and Weyl, ``sqrt(a + b) <= sqrt a + sqrt b``), and the
    distances are compared squared (the thresholds are positive). Row 2's clearance is 0 for
    a following neighbour, so the eps of row 3 counts only when one is not following."""
    eps, v = params.clearance_m, params.v_max_m_s
    table = nb.table
    cxx, _cxy, _cyx, cyy, r_max, a_max, alone = table[:, COVARIANCE.start :].max(axis=0).tolist()
    spread = params.xi * (math.sqrt(max(own_trace_m2, 0.0)) + math.sqrt(max(cxx + cyy, 0.0)))
    reach = own_radius_m + r_max
    to_ref = reach + eps + 2.0 * (unseen_motion_m(a_max, params.dt_s, v) + moved_m)
    to_pos = reach + eps * alone + spread + v * a_max + moved_m
    d = table[:, : POSITION.stop] - np.array([px, py, px, py])
    d *= d
    inflate = 1.0 + 1e-12  # rounding of the squares never makes the bound clear a row
    near = d[:, 0] + d[:, 1] < to_ref * to_ref * inflate
    near |= d[:, 2] + d[:, 3] < to_pos * to_pos * inflate
    return np.flatnonzero(near)


def guard_reference(
    proposed_m: FloatArray,
    in_force_m: FloatArray | None,
    own_radius_m: float,
    own_covariance_m2: FloatArray,
    nb: Neighbours,
    params: GuardParams,
    obstacles_m: FloatArray | None = None,
) -> GuardResult:
    """The guarded reference (module docstring). ``in_force_m`` is ``P``, the reference last
    sent (None before the first: the proposal is its own anchor)."""
    anchor = proposed_m if in_force_m is None else in_force_m
    limit_m = params.v_max_m_s * params.dt_s
    proposed_m, clipped = _within_reach(anchor, proposed_m, limit_m)
    k = int(nb.table.shape[0])
    if provably_clear(
        anchor, proposed_m, own_radius_m, own_covariance_m2, nb, params, obstacles_m
    ):
        return GuardResult(proposed_m, clipped, False, np.zeros(k, dtype=bool), math.inf)
    normals, beta, owner = guard_rows(
        anchor, proposed_m, own_radius_m, own_covariance_m2, nb, params, obstacles_m
    )
    violated = np.zeros(k, dtype=bool)
    if beta.shape[0] == 0:
        return GuardResult(proposed_m, clipped, False, violated, math.inf)
    x, y = float(proposed_m[0]), float(proposed_m[1])
    slack = normals @ np.array([x, y]) - beta
    min_slack = float(slack.min())
    scale_m = 1.0 + abs(x) + abs(y)
    if min_slack >= -SLACK_TOL_M * scale_m:
        return GuardResult(proposed_m, clipped, False, violated, min_slack)
    bad = owner[slack < -SLACK_TOL_M * scale_m]
    violated[bad[bad >= 0]] = True
    res = project_exact_rows(x, y, normals, beta)
    held = bool(res.infeasible)
    target = np.array(anchor, dtype=np.float64, copy=True) if held else res.scale
    target, _ = _within_reach(anchor, target, limit_m, rel_tol=0.0)
    return GuardResult(target, True, held, violated, min_slack)


def _within_reach(
    anchor_m: FloatArray,
    proposed_m: FloatArray,
    limit_m: float,
    rel_tol: float = DISPLACEMENT_REL_TOL,
) -> tuple[FloatArray, bool]:
    """The proposal, moved back onto the ``v_max dt`` disc around ``P`` if it lies beyond it
    by more than ``rel_tol`` (module docstring, "Reach"; the step's own limit allows
    ``DISPLACEMENT_REL_TOL``, a correction none), and whether it was."""
    dx = float(proposed_m[0]) - float(anchor_m[0])
    dy = float(proposed_m[1]) - float(anchor_m[1])
    length_m = math.hypot(dx, dy)
    if length_m <= limit_m * (1.0 + rel_tol):
        return proposed_m, False
    shrink = limit_m / length_m
    return np.array([anchor_m[0] + dx * shrink, anchor_m[1] + dy * shrink]), True
