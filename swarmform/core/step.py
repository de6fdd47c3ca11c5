"""One control step of agent i (ALGORITHM "One control step", paper eqs. 7-47).

Order: tracking + consensus (eq. 10 with the operator rate applied directly and the
obstacle repulsion mapped by J^+, ALGORITHM step 2 / eq. 43) -> projection of the scale
onto the linearised chance constraints (eqs. 25-38) -> speed limit (eqs. 39-40) -> Euler
update (eq. 42) -> reference (eq. 41) and diagnostics.

Safety argument (why the new scale satisfies every quadratic constraint when the current
one does): the tangent half-planes (:mod:`swarmform.core.linearise`) contain the current
feasible scale and lie inside the safe set; the projection lands in their intersection;
the new scale ``s + dt beta (proj - s)`` is a convex combination of the two because
``dt beta <= 1`` (``dt <= 1`` is validated, ``beta <= 1`` by eq. 40).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

from swarmform.core.apf import repulsion, repulsion_all
from swarmform.core.chance import lambda_max_2x2, lambda_max_scalar
from swarmform.core.consensus import consensus_term
from swarmform.core.formation import Formation, PairSet
from swarmform.core.limits import speed_factor
from swarmform.core.linearise import NULL_DIRECTION_REL, linearise_pairs
from swarmform.core.projection import (
    ProjectionResult,
    project_exact_rows,
    project_piqp_rows,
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


@dataclass(frozen=True)
class StepDiagnostics:
    """Per-step diagnostics; arrays are over the constrained pairs (P of them)."""

    pair_index: IntArray  # (P,2)
    active: BoolArray  # (P,) half-plane tight at the projected scale
    margin_m: FloatArray  # (P,) planned distance under eta_new - (r_j + r_k + eps + xi sqrt(l))
    p_coll_upper: FloatArray  # (P,) eq. 17 bound with the planned distance
    projection_acted: bool
    speed_limited: bool
    infeasible: bool
    obstacle_clearance_m: float  # rho_i (eq. 45) at eta; +inf without obstacles
    repulsion_m_s: FloatArray  # (2,) v_rep (eq. 46)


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


def _pair_covariance(
    cov_m2: FloatArray, pairs: PairSet
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. 12: entries (xx, xy + yx, yy) of ``Sigma_jk = Sigma_j + Sigma_k``.

    The off-diagonal is returned as the *sum* of both off-diagonal entries (twice the
    symmetrised value), which is what both the eigenvalue and ``n^T Sigma n`` need.
    """
    flat = cov_m2.reshape(-1, 4)
    s = flat[pairs.first] + flat[pairs.second]
    return s[:, 0], s[:, 1] + s[:, 2], s[:, 3]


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


def _linearise(
    sx: float, sy: float, pairs: PairSet, d_req_m: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Tangent half-planes at the radial boundary point (linearise.py) as (P,2) unit
    normals and offsets. Fast path when no pair can have a null direction: then
    ``q = u^T Gamma u >= min(u_x^2, u_y^2) trace(Gamma) > 0`` for every pair, singular
    Gamma or not; otherwise the general :func:`linearise_pairs`."""
    norm_s = math.hypot(sx, sy)
    if norm_s > 0.0 and not pairs.has_zero:
        ux, uy = sx / norm_s, sy / norm_s
        if min(ux * ux, uy * uy) > 10.0 * NULL_DIRECTION_REL:
            normals = pairs.gamma_xy * (ux, uy)  # Gamma u, (P,2)
            q = np.dot(normals, (ux, uy))  # u^T Gamma u
            norm_a = np.hypot(normals[:, 0], normals[:, 1])
            normals /= norm_a[:, None]
            beta: FloatArray = d_req_m * np.sqrt(q) / norm_a
            return normals, beta
    n_x, n_y, beta = linearise_pairs(sx, sy, pairs.gamma_x, pairs.gamma_y, d_req_m)
    normals = np.empty((n_x.shape[0], 2))
    normals[:, 0] = n_x
    normals[:, 1] = n_y
    return normals, beta


# Up to this many pairs the pair pipeline runs on Python floats: a numpy call costs ~1 us,
# more than the whole per-pair arithmetic. Both paths compute the same equations.
SMALL_PAIRS = 10

ArrayRows = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]
FloatRows = tuple[
    list[float], list[float], list[float], list[float], list[list[float]], list[float]
]


def _float_path_applies(sx: float, sy: float, pairs: PairSet) -> bool:
    """Few pairs and the fast-path linearisation applies (no null direction, no Gamma=0)."""
    if len(pairs.rows) > SMALL_PAIRS or pairs.has_zero:
        return False
    norm_s = math.hypot(sx, sy)
    if not norm_s > 0.0:
        return False
    return min(sx * sx, sy * sy) / (norm_s * norm_s) > 10.0 * NULL_DIRECTION_REL


def _constraints_arrays(
    cov: FloatArray, pairs: PairSet, params: ControllerParams, extra: FloatArray | None
) -> ArrayRows:
    """Eqs. 12, 21, 27 over all pairs (numpy): ``(sxx, sxy + syx, syy, R, d_base, d_req)``
    with ``R = r_j + r_k + eps`` and ``d_base = R + xi sqrt(lambda_jk)``."""
    sxx, sxy2, syy = _pair_covariance(cov, pairs)
    # lambda_max (closed form): ((a + c) + hypot(a - c, 2b)) / 2, clamped at 0
    lam2 = sxx + syy
    lam2 += np.hypot(sxx - syy, sxy2)
    np.maximum(lam2, 0.0, out=lam2)
    collision_r = pairs.radius_sum_m + params.clearance_m
    d_base = np.sqrt(lam2)
    d_base *= params.xi * math.sqrt(0.5)
    d_base += collision_r
    d_req = d_base if extra is None else d_base + extra[pairs.first] + extra[pairs.second]
    return sxx, sxy2, syy, collision_r, d_base, d_req


def _constraints_floats(
    cov: FloatArray,
    pairs: PairSet,
    params: ControllerParams,
    extra: FloatArray | None,
    sx: float,
    sy: float,
) -> FloatRows:
    """Float version of :func:`_constraints_arrays` + :func:`_linearise` (fast case).

    Returns ``(sxx, sxy + syx, syy, d_base, normals [[n_x, n_y]], beta)`` (``R`` is
    recomputed from the pair rows when needed).
    """
    flat = cov.reshape(-1, 4).tolist()
    e = extra.tolist() if extra is not None else None
    norm_s = math.hypot(sx, sy)
    ux, uy = sx / norm_s, sy / norm_s
    half_xi = params.xi * math.sqrt(0.5)
    eps = params.clearance_m
    l_sxx: list[float] = []
    l_sxy: list[float] = []
    l_syy: list[float] = []
    l_d: list[float] = []
    l_n: list[list[float]] = []
    l_b: list[float] = []
    for j, k, _dcx, _dcy, gx, gy, rsum in pairs.rows:
        a0, a1, a2, a3 = flat[j]
        b0, b1, b2, b3 = flat[k]
        sxx = a0 + b0
        sxy2 = a1 + a2 + b1 + b2
        syy = a3 + b3
        lam2 = max(sxx + syy + math.hypot(sxx - syy, sxy2), 0.0)
        d_base = rsum + eps + half_xi * math.sqrt(lam2)
        d_req = d_base if e is None else d_base + e[j] + e[k]
        ax = gx * ux
        ay = gy * uy
        norm_a = math.hypot(ax, ay)
        l_sxx.append(sxx)
        l_sxy.append(sxy2)
        l_syy.append(syy)
        l_d.append(d_base)
        l_n.append([ax / norm_a, ay / norm_a])
        l_b.append(d_req * math.sqrt(ax * ux + ay * uy) / norm_a)
    return l_sxx, l_sxy, l_syy, l_d, l_n, l_b


def _diagnostics_arrays(
    pairs: PairSet, rows: ArrayRows, sx_n: float, sy_n: float, cos_n: float, sin_n: float
) -> tuple[FloatArray, FloatArray]:
    """Planned distance margin and eq. 17 bound at eta_new (numpy).

    ``delta_jk = R(phi) diag(dc) s`` in the world frame (Sigma is in the world frame);
    ``(sigma d)^2 = delta^T Sigma_jk delta`` and ``z = (R - d)/sigma = (R - d) d/(sigma d)``.
    """
    sxx, sxy2, syy, collision_r, d_base, _ = rows
    dxs = pairs.dc_x_m * sx_n
    dys = pairs.dc_y_m * sy_n
    bwx = dxs * cos_n - dys * sin_n
    bwy = dxs * sin_n + dys * cos_n
    dist = np.hypot(bwx, bwy)
    margin: FloatArray = dist - d_base
    var_d2 = bwx * (sxx * bwx + sxy2 * bwy) + syy * bwy * bwy
    np.maximum(var_d2, 0.0, out=var_d2)
    sigma_d = np.sqrt(var_d2)
    # floor sigma at 1e-12 of the distance so that z cannot overflow (degenerate Sigma)
    np.maximum(sigma_d, dist * 1e-12 + 1e-300, out=sigma_d)
    z = collision_r - dist
    z *= dist
    z /= sigma_d
    p_upper: FloatArray = ndtr(z)
    if float(dist.min()) <= 0.0:
        # coincident planned positions: the bound is 1 (z is 0/0 there)
        p_upper = np.where(dist > 0.0, p_upper, 1.0)
    return margin, p_upper


def _diagnostics_floats(
    pairs: PairSet,
    rows: FloatRows,
    clearance_m: float,
    sx_n: float,
    sy_n: float,
    cos_n: float,
    sin_n: float,
) -> tuple[FloatArray, FloatArray]:
    """Float version of :func:`_diagnostics_arrays` (``Phi(z) = erfc(-z/sqrt 2)/2``)."""
    l_sxx, l_sxy, l_syy, l_d, _, _ = rows
    margins: list[float] = []
    probs: list[float] = []
    inv_sqrt2 = 1.0 / math.sqrt(2.0)
    for idx, (_j, _k, dcx, dcy, _gx, _gy, rsum) in enumerate(pairs.rows):
        dxs = dcx * sx_n
        dys = dcy * sy_n
        bwx = dxs * cos_n - dys * sin_n
        bwy = dxs * sin_n + dys * cos_n
        dist = math.hypot(bwx, bwy)
        margins.append(dist - l_d[idx])
        var_d2 = max(bwx * (l_sxx[idx] * bwx + l_sxy[idx] * bwy) + l_syy[idx] * bwy * bwy, 0.0)
        sigma_d = max(math.sqrt(var_d2), dist * 1e-12 + 1e-300)
        if dist > 0.0:
            z = (rsum + clearance_m - dist) * dist / sigma_d
            probs.append(0.5 * math.erfc(-z * inv_sqrt2))
        else:
            probs.append(1.0)
    return np.array(margins), np.array(probs)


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
       ``s + s_dot`` (eq. 38, exact or PIQP) and ``s_dot <- proj - s`` (eq. 37).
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
    )
    c00, c01, c10, c11 = cov[i].ravel().tolist()
    lam_i = lambda_max_scalar(c00, 0.5 * (c01 + c10), c11)
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    qx = cos_p * sx * cx - sin_p * sy * cy + tx
    qy = sin_p * sx * cx + cos_p * sy * cy + ty
    inflation = (
        float(formation.radii_m[i]) + params.obstacle_clearance_m + params.xi * math.sqrt(lam_i)
    )
    vrx, vry, rho = repulsion(qx, qy, inp.obstacles, inflation, params.rho0_m, params.apf_gain)
    cmd = inp.eta_rate_cmd.tolist()
    cons_l = cons.tolist()
    if params.repulsion_set == "all":
        participants = (
            np.ones(n, dtype=bool) if inp.constraint_mask is None else inp.constraint_mask.copy()
        )
        participants[i] = True
        own_cov = cov if inp.repulsion_covariances_m2 is None else inp.repulsion_covariances_m2
        flat = own_cov.reshape(-1, 4)
        lam_all = lambda_max_2x2(flat[:, 0], 0.5 * (flat[:, 1] + flat[:, 2]), flat[:, 3])
        inflation_all = (
            formation.radii_m + params.obstacle_clearance_m + params.xi * np.sqrt(lam_all)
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
    if inp.constraint_mask is not None and not bool(np.all(inp.constraint_mask)):
        excluded = frozenset(int(j) for j in np.flatnonzero(~inp.constraint_mask) if j != i)
    pairs = formation.pairs(i, params.constraint_set, excluded)
    extra = _discrepancy_m(formation, inp) if params.discrepancy_margin else None
    small = _float_path_applies(sx, sy, pairs)
    if small:
        rows_f = _constraints_floats(cov, pairs, params, extra, sx, sy)
        normals, beta = np.array(rows_f[4]), np.array(rows_f[5])
    else:
        rows_a = _constraints_arrays(cov, pairs, params, extra)
        normals, beta = _linearise(sx, sy, pairs, rows_a[5])
    target_x, target_y = sx + rate[1], sy + rate[2]
    proj: ProjectionResult
    if params.projection == "piqp":
        proj = project_piqp_rows(target_x, target_y, normals, beta)
    else:
        proj = project_exact_rows(target_x, target_y, normals, beta)
    px, py = proj.scale.tolist()
    rate[1] = px - sx
    rate[2] = py - sy

    # --- 4. speed limit (eqs. 39-40), 5. Euler (eq. 42)
    if not all(math.isfinite(v) for v in rate):
        rate = [0.0] * 5
    b = speed_factor(jac, (rate[0], rate[1], rate[2], rate[3], rate[4]), params.v_max_m_s)
    dt = params.dt_s
    rate = [v * b for v in rate]
    if proj.acted:
        feedforward[1], feedforward[2] = px - sx, py - sy
    feedforward = [v * b if math.isfinite(v) else 0.0 for v in feedforward]
    eta_new_l = [eta_k + dt * r_k for eta_k, r_k in zip(eta.tolist(), rate, strict=True)]
    eta_new = np.array(eta_new_l)
    phi_n, sx_n, sy_n, tx_n, ty_n = eta_new_l
    cos_n, sin_n = math.cos(phi_n), math.sin(phi_n)
    ref = np.array(
        [cos_n * sx_n * cx - sin_n * sy_n * cy + tx_n, sin_n * sx_n * cx + cos_n * sy_n * cy + ty_n]
    )

    # --- diagnostics at eta_new: planned distance, margin, eq. 17 bound
    if small:
        margin, p_upper = _diagnostics_floats(
            pairs, rows_f, params.clearance_m, sx_n, sy_n, cos_n, sin_n
        )
    else:
        margin, p_upper = _diagnostics_arrays(pairs, rows_a, sx_n, sy_n, cos_n, sin_n)
    if not (math.isfinite(rho) or rho == math.inf):
        rho = -1e300
    diagnostics = StepDiagnostics(
        pair_index=pairs.pair_index,
        active=proj.active,
        margin_m=margin,
        p_coll_upper=p_upper,
        projection_acted=proj.acted,
        speed_limited=b < 1.0,
        infeasible=proj.infeasible,
        obstacle_clearance_m=rho,
        repulsion_m_s=np.array([vrx, vry]),
    )
    return StepResult(
        eta=eta_new,
        eta_rate=np.array(rate),
        reference_m=ref,
        diagnostics=diagnostics,
        feedforward_rate=np.array(feedforward),
    )
