"""One control step of agent i (ALGORITHM "One control step", paper eqs. 7-47).

Order: tracking + consensus (eq. 10 with the operator rate applied directly and the
obstacle repulsion mapped by J^+, ALGORITHM step 2 / eq. 43) -> projection of the scale
onto the linearised chance constraints (eqs. 25-38, :mod:`swarmform.core.constraints`) ->
speed limit (eqs. 39-40) -> Euler update (eq. 42) -> reference (eq. 41) and diagnostics
(eqs. 17, 21 at the new parameters, evaluated when read).

Safety argument (why the new scale satisfies every quadratic constraint when the current
one does): the tangent half-planes (:mod:`swarmform.core.linearise`) contain the current
feasible scale and lie inside the safe set; the projection lands in their intersection;
the new scale ``s + dt beta (proj - s)`` is a convex combination of the two because
``dt beta <= 1`` (``dt <= 1`` is validated, ``beta <= 1`` by eq. 40).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from swarmform.core.apf import repulsion, repulsion_all
from swarmform.core.chance import lambda_max, required_distance_m
from swarmform.core.consensus import consensus_term
from swarmform.core.constraints import PlannedPairs, project_scale
from swarmform.core.formation import Formation, PairSet
from swarmform.core.limits import (
    DISPLACEMENT_REL_TOL,
    displacement_factor,
    point_displacement_m,
    speed_factor,
)
from swarmform.core.transform import _jacobian_entries, _pinv_entries

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class ControllerParams:
    """Controller constants (ALGORITHM "Reference code's settings" for typical values).

    ``dt_s`` in (0, 1] (eq. 42 / the convex-combination argument); ``consensus_gain`` is
    lambda of eq. 10 (``dt * lambda * N < 2`` for stability, ``dt * lambda < 2`` when
    ``normalise_consensus``); ``xi`` from :func:`xi_from_p_coll`; ``clearance_m`` is
    epsilon of eq. 11, ``obstacle_clearance_m`` epsilon_obs of eq. 45, ``rho0_m`` and
    ``apf_gain`` rho_0 and mu of eq. 44. ``discrepancy_margin``: see :func:`step`.
    """

    dt_s: float
    consensus_gain: float
    normalise_consensus: bool
    v_max_m_s: float
    xi: float
    clearance_m: float
    obstacle_clearance_m: float
    rho0_m: float
    apf_gain: float
    constraint_set: Literal["own", "all"] = "all"
    projection: Literal["exact", "piqp"] = "exact"
    discrepancy_margin: bool = False
    repulsion_set: Literal["own", "all"] = "own"
    consensus_trim_f: int = 0  # W-MSR's F (core.consensus); 0 is the linear eq. 10

    def __post_init__(self) -> None:
        checks = {
            "dt_s must be in (0, 1]": 0.0 < self.dt_s <= 1.0,
            "consensus_gain must be >= 0": self.consensus_gain >= 0.0,
            "v_max_m_s must be > 0": self.v_max_m_s > 0.0,
            "xi must be >= 0": self.xi >= 0.0,
            "clearance_m must be >= 0": self.clearance_m >= 0.0,
            "obstacle_clearance_m must be >= 0": self.obstacle_clearance_m >= 0.0,
            "rho0_m must be > 0": self.rho0_m > 0.0,
            "apf_gain must be >= 0": self.apf_gain >= 0.0,
            "consensus_trim_f must be >= 0": self.consensus_trim_f >= 0,
        }
        for message, ok in checks.items():
            if not ok:
                raise ValueError(message)
        values = (
            self.dt_s,
            self.consensus_gain,
            self.v_max_m_s,
            self.xi,
            self.clearance_m,
            self.obstacle_clearance_m,
            self.rho0_m,
            self.apf_gain,
        )
        if not all(math.isfinite(v) for v in values):
            raise ValueError("controller parameters must be finite")
        if self.constraint_set not in ("own", "all"):
            raise ValueError(f"constraint_set must be 'own' or 'all': {self.constraint_set!r}")
        if self.repulsion_set not in ("own", "all"):
            raise ValueError(f"repulsion_set must be 'own' or 'all': {self.repulsion_set!r}")
        if self.projection not in ("exact", "piqp"):
            raise ValueError(f"projection must be 'exact' or 'piqp': {self.projection!r}")


@dataclass(frozen=True)
class StepInput:
    """Everything agent ``index`` knows at this tick (see CONTRACTS.md)."""

    index: int
    eta: FloatArray  # (5,) own copy eta_i
    neighbour_etas: FloatArray  # (N,5) latest copies; row index ignored
    consensus_mask: BoolArray  # (N,) rows entering the consensus sum; row index ignored
    covariances_m2: FloatArray  # (N,2,2) Sigma_j (caller inflates stale ones)
    eta_rate_cmd: FloatArray  # (5,) operator's parameter rate, applied directly
    obstacles: FloatArray  # (M,3) circles (x_m, y_m, radius_m)
    constraint_mask: BoolArray | None = None  # (N,) False: agent leaves every pair (lost)
    # (N,2,2) each robot's own estimate covariance for the formation repulsion, when the
    # caller inflated `covariances_m2` for stale data: staleness makes a neighbour's position
    # uncertain relative to us (pair constraints), not the VRB point we plan for it.
    repulsion_covariances_m2: FloatArray | None = None
    # (N,2) the base configuration of the previous reference, when it differs from
    # `formation.base_m` (a shape morph moves the base each tick): the true speed limit
    # (eqs. 39-40 and :func:`swarmform.core.limits.displacement_factor`) bounds the
    # displacement from that reference, base motion included.
    previous_base_m: FloatArray | None = None
    # Constraint pairs replacing `formation.pairs(...)` (a morph's path pairs,
    # :func:`swarmform.core.morph.path_pairs`): the same rows, built from other differences.
    pairs: PairSet | None = None


@dataclass(frozen=True)
class StepDiagnostics:
    """Per-step diagnostics; arrays are over the constrained pairs (P of them).

    ``margin_m`` and ``p_coll_upper`` are evaluated on first access (from ``planned``,
    which holds copies of what they need): a control loop reads them at the telemetry
    rate, not every tick, and they cost as much as the constraints themselves.
    """

    pair_index: IntArray  # (P,2)
    active: BoolArray  # (P,) half-plane tight at the projected scale
    projection_acted: bool
    speed_limited: bool
    infeasible: bool
    obstacle_clearance_m: float  # rho_i (eq. 45) at eta; +inf without obstacles
    repulsion_m_s: FloatArray  # (2,) v_rep (eq. 46)
    rows_projected: int  # half-planes the projection was given (< P when pruned)
    planned: PlannedPairs = field(repr=False, compare=False)

    @cached_property
    def _margin(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.planned.margin()

    @property
    def margin_m(self) -> FloatArray:
        """(P,) planned distance under eta_new - (r_j + r_k + eps + xi sqrt(lambda_jk))."""
        return self._margin[0]

    @cached_property
    def p_coll_upper(self) -> FloatArray:
        """(P,) eq. 17 bound at the planned distance under eta_new."""
        _, distance_m, sigma_m = self._margin
        return self.planned.bound(distance_m, sigma_m)


@dataclass(frozen=True)
class StepResult:
    """New eta, the applied rate (eta_new = eta + dt * eta_rate), reference and diagnostics."""

    eta: FloatArray
    eta_rate: FloatArray
    reference_m: FloatArray  # (2,) eq. 41 at eta_new
    diagnostics: StepDiagnostics
    # (5,) the rate without the consensus term: operator command + repulsion, scaled by the
    # speed factor, with the projected scale rate when the projection acted. Neighbours
    # extrapolate a late copy of eta with it; extrapolating with the full rate would feed
    # the consensus term back through the delay and sustain oscillations.
    feedforward_rate: FloatArray = field(default_factory=lambda: np.zeros(5))


def _discrepancy_m(formation: Formation, inp: StepInput) -> FloatArray:
    """Open problem 1: per agent m, ``max_l ||q_m(eta_i) - q_m(eta_l)||`` over used rows l.

    Added (as ``e_j + e_k``) to pair (j,k)'s required distance: by the triangle inequality
    the references that j and k compute from any two used copies are then at least the
    planned distance minus that sum apart. Zero when no row is used.
    """
    used = np.array(inp.consensus_mask, dtype=bool, copy=True)
    used[inp.index] = False
    rows = inp.neighbour_etas[used]
    if rows.shape[0] == 0:
        return np.zeros(formation.n)
    phi = rows[:, 0]
    cos_p, sin_p = np.cos(phi), np.sin(phi)
    # M_l = R_l S_l: (L,2,2)
    m_l = np.empty((rows.shape[0], 2, 2))
    m_l[:, 0, 0] = cos_p * rows[:, 1]
    m_l[:, 0, 1] = -sin_p * rows[:, 2]
    m_l[:, 1, 0] = sin_p * rows[:, 1]
    m_l[:, 1, 1] = cos_p * rows[:, 2]
    p_i, sx, sy = float(inp.eta[0]), float(inp.eta[1]), float(inp.eta[2])
    m_i = np.array(
        [[math.cos(p_i) * sx, -math.sin(p_i) * sy], [math.sin(p_i) * sx, math.cos(p_i) * sy]]
    )
    d_m = m_i[None, :, :] - m_l  # (L,2,2)
    d_t = inp.eta[3:5][None, :] - rows[:, 3:5]  # (L,2)
    diff = np.einsum("lab,nb->lna", d_m, formation.base_m) + d_t[:, None, :]
    out: FloatArray = np.max(np.hypot(diff[..., 0], diff[..., 1]), axis=0)
    return out


def step(formation: Formation, params: ControllerParams, inp: StepInput) -> StepResult:
    """One control step of agent ``inp.index`` (ALGORITHM steps 1-7).

    1. J (eq. 8), J^+ (eq. 9) at the own copy eta_i.
    2. ``eta_dot = eta_dot_cmd + J^+ v_rep - lambda sum_j (eta_i - eta_j)`` (eq. 10/43,
       wrapped phi differences, masked rows, optional 1/|used| normalisation; v_rep from
       eqs. 44-47 with Sigma_i). With ``repulsion_set == "all"`` the repulsion term is
       ``mean_k J_k^+ v_rep,k`` over every robot at the own copy of eta
       (:func:`swarmform.core.apf.repulsion_all`).
    3. Per pair of ``params.constraint_set``: ``Sigma_jk``, ``lambda_jk``, required distance
       ``r_j + r_k + eps + xi sqrt(lambda_jk)`` (eqs. 12-27), plus, if
       ``params.discrepancy_margin``, ``e_j + e_k`` with ``e_m`` the largest position
       discrepancy ``||q_m(eta_i) - q_m(eta_l)||`` over the used consensus rows l (open
       problem 1); conservative tangent half-planes at the current scale; projection of
       ``s + s_dot`` (eq. 38, exact or PIQP; rows that provably cannot bind are left out,
       :mod:`swarmform.core.constraints`) and ``s_dot <- proj - s`` (eq. 37).
    4. Speed limit on ``||J eta_dot||`` (eqs. 39-40). 5. Euler (eq. 42).
    Every output is finite for finite input (a non-finite intermediate rate, possible only
    through overflow, is replaced by zero).
    """
    i = inp.index
    eta = inp.eta
    cov = inp.covariances_m2
    n = formation.n
    if inp.neighbour_etas.shape[0] != n or cov.shape[0] != n or not 0 <= i < n:
        raise ValueError(f"StepInput does not match the formation (N = {n}, index {i})")
    phi, sx, sy, tx, ty = eta.tolist()
    cx, cy = formation.base_xy(i)
    jac = _jacobian_entries(phi, sx, sy, cx, cy)
    pinv = _pinv_entries(jac)

    # --- 2. tracking + consensus + repulsion (eqs. 10, 43-47)
    cons, _ = consensus_term(
        eta,
        inp.neighbour_etas,
        inp.consensus_mask,
        i,
        params.consensus_gain,
        params.normalise_consensus,
        params.consensus_trim_f,
    )
    c00, c01, c10, c11 = cov[i].ravel().tolist()
    inflation = required_distance_m(
        float(formation.radii_m[i]),
        params.obstacle_clearance_m,
        params.xi,
        lambda_max(c00, 0.5 * (c01 + c10), c11),
    )
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    qx = cos_p * sx * cx - sin_p * sy * cy + tx
    qy = sin_p * sx * cx + cos_p * sy * cy + ty
    vrx, vry, rho = repulsion(qx, qy, inp.obstacles, inflation, params.rho0_m, params.apf_gain)
    cmd = inp.eta_rate_cmd.tolist()
    cons_l = cons.tolist()
    if params.repulsion_set == "all":
        participants = (
            np.ones(n, dtype=bool) if inp.constraint_mask is None else inp.constraint_mask.copy()
        )
        participants[i] = True
        own_cov = cov if inp.repulsion_covariances_m2 is None else inp.repulsion_covariances_m2
        inflation_all = required_distance_m(
            formation.radii_m,
            params.obstacle_clearance_m,
            params.xi,
            lambda_max(
                own_cov[:, 0, 0], 0.5 * (own_cov[:, 0, 1] + own_cov[:, 1, 0]), own_cov[:, 1, 1]
            ),
        )
        rep = repulsion_all(
            eta,
            formation.base_m,
            inp.obstacles,
            inflation_all,
            params.rho0_m,
            params.apf_gain,
            participants,
        ).tolist()
        feedforward = [cmd[k] + rep[k] for k in range(5)]
    else:
        feedforward = [cmd[k] + pinv[k][0] * vrx + pinv[k][1] * vry for k in range(5)]
    rate = [feedforward[k] - cons_l[k] for k in range(5)]

    # --- 3. chance constraints, linearisation, projection (eqs. 12-38)
    excluded: frozenset[int] = frozenset()
    if inp.constraint_mask is not None and not bool(inp.constraint_mask.all()):
        excluded = frozenset(int(j) for j in np.flatnonzero(~inp.constraint_mask) if j != i)
    pairs = (
        formation.pairs(i, params.constraint_set, excluded) if inp.pairs is None else inp.pairs
    )
    extra = _discrepancy_m(formation, inp) if params.discrepancy_margin else None
    proj = project_scale(
        pairs,
        formation.radii_m,
        cov,
        params.clearance_m,
        params.xi,
        extra,
        (sx, sy),
        (sx + rate[1], sy + rate[2]),
        params.projection,
    )
    px, py = proj.scale_x, proj.scale_y
    rate[1] = px - sx
    rate[2] = py - sy

    # --- 4. speed limit (eqs. 39-40) and the true displacement limit, 5. Euler (eq. 42)
    if not all(map(math.isfinite, rate)):
        rate = [0.0] * 5
    b = speed_factor(jac, (rate[0], rate[1], rate[2], rate[3], rate[4]), params.v_max_m_s)
    dt = params.dt_s
    rate = [v * b for v in rate]
    # eq. 40 bounds the linearised velocity; the reference itself must not move further than
    # v_max dt: the own point, or every point when the copy carries every robot's repulsion
    limit_m = params.v_max_m_s * dt
    step_l = [dt * v for v in rate]
    own_only = params.repulsion_set != "all" and inp.previous_base_m is None
    if own_only and point_displacement_m(
        (phi, sx, sy, tx, ty), step_l, (cx, cy), (cx, cy)
    ) <= limit_m * (1.0 + DISPLACEMENT_REL_TOL):
        alpha = 1.0
    else:
        if params.repulsion_set == "all":
            base_new = formation.base_m
            base_old = base_new if inp.previous_base_m is None else inp.previous_base_m
        else:
            base_new = formation.base_m[i : i + 1]
            base_old = base_new if inp.previous_base_m is None else inp.previous_base_m[i : i + 1]
        alpha = displacement_factor(eta, step_l, base_new, base_old, limit_m)
    if alpha < 1.0:
        rate = [v * alpha for v in rate]
        b *= alpha
    if proj.acted:
        feedforward[1], feedforward[2] = px - sx, py - sy
    feedforward = [v * b if math.isfinite(v) else 0.0 for v in feedforward]
    eta_new_l = [eta_k + dt * r_k for eta_k, r_k in zip((phi, sx, sy, tx, ty), rate, strict=True)]
    eta_new = np.array(eta_new_l)
    phi_n, sx_n, sy_n, tx_n, ty_n = eta_new_l
    cos_n, sin_n = math.cos(phi_n), math.sin(phi_n)
    ref = np.array(
        [cos_n * sx_n * cx - sin_n * sy_n * cy + tx_n, sin_n * sx_n * cx + cos_n * sy_n * cy + ty_n]
    )

    # --- diagnostics at eta_new: planned distance, margin, eq. 17 bound (on access)
    if not (math.isfinite(rho) or rho == math.inf):
        rho = -1e300
    diagnostics = StepDiagnostics(
        pair_index=pairs.pair_index,
        active=proj.active,
        projection_acted=proj.acted,
        speed_limited=b < 1.0,
        infeasible=proj.infeasible,
        obstacle_clearance_m=rho,
        repulsion_m_s=np.array([vrx, vry]),
        rows_projected=proj.rows_used,
        planned=PlannedPairs(
            pairs, cov.copy(), params.clearance_m, params.xi, phi_n, sx_n, sy_n
        ),
    )
    return StepResult(
        eta=eta_new,
        eta_rate=np.array(rate),
        reference_m=ref,
        diagnostics=diagnostics,
        feedforward_rate=np.array(feedforward),
    )
