"""Conservative linearisation of ``s^T Gamma s >= gamma`` (replaces paper eqs. 28-34).

The paper's half-plane (normal ``Gamma s`` through the point where the ray ``s - alpha
Gamma s`` meets the ellipse) is not tangent to the ellipse and can admit unsafe scales, and
its root can be complex (ALGORITHM step 4, defect 3). Here every half-plane is the
**tangent half-plane at a boundary point** of the ellipse ``E = {s : s^T Gamma s <= gamma}``.

Construction. Pick a direction ``u != 0`` with ``q_u = u^T Gamma u > 0`` (normally
``u = s``); the radial boundary point is ``s_b = u sqrt(gamma / q_u)`` (so
``s_b^T Gamma s_b = gamma``) and the tangent half-plane is ``(Gamma s_b)^T x >= gamma``,
equivalently ``a^T x >= d`` with ``a = Gamma u / sqrt(q_u)`` and ``d = sqrt(gamma)`` (the
required distance in metres).

Proof of conservativeness (valid for any PSD ``Gamma``, singular included). Gamma is PSD,
so ``<x, y>_Gamma = x^T Gamma y`` satisfies Cauchy-Schwarz:
``(s_b^T Gamma x)^2 <= (s_b^T Gamma s_b)(x^T Gamma x) = gamma x^T Gamma x``. If ``x``
satisfies the half-plane, ``s_b^T Gamma x >= gamma > 0``, hence
``gamma^2 <= gamma x^T Gamma x``, i.e. ``x^T Gamma x >= gamma``. So every scale satisfying
the half-plane satisfies the quadratic constraint. (For ``gamma = 0`` the quadratic
constraint holds trivially.)

Moreover, with ``u = s``: ``a^T s = sqrt(s^T Gamma s)``, so the current scale satisfies its
half-plane **iff** it satisfies the quadratic constraint; a feasible current scale is never
cut off (this is what lets the projection + Euler convex-combination argument work).

Special inputs (every output is finite):
- ``s = 0``: ``u = (1, 1)`` (any direction is a valid tangent point).
- ``u`` (numerically) in the null space of ``Gamma`` (singular ``Gamma``, e.g. ``dc_x = 0``
  and ``s_y = 0``): ``u`` becomes the unit vector of ``Gamma``'s dominant axis carrying the
  sign of the current component (``+`` when it is 0). For ``Gamma = diag(0, g_y)`` this
  gives exactly ``sign(s_y) s'_y >= sqrt(gamma / g_y)``, the side of the current sign
  of the exactly linear constraint ``|s_y| >= sqrt(gamma/g_y)``.
- ``Gamma = 0`` (coincident base coordinates; the constraint is unsatisfiable for
  ``gamma > 0``): the marker row ``n = (0, 0)``, ``beta = d``, i.e. ``0 >= d``, which is
  trivially infeasible and is reported as such by the projection.

Rows are returned with a **unit** normal ``n = a / ||a||`` and offset ``beta = d / ||a||``
(in scale units), which the projection needs for a meaningful "most violated" choice.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# A direction with u^T Gamma u below this fraction of trace(Gamma) is treated as lying in
# the null space (the tangent point would be astronomically far and ill-conditioned).
NULL_DIRECTION_REL = 1e-12


def linearise_pairs(
    s_x: float | FloatArray,
    s_y: float | FloatArray,
    gamma_x: FloatArray,
    gamma_y: FloatArray,
    required_distance_m: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Tangent half-planes ``n^T s' >= beta`` for ``s^T diag(gamma_x, gamma_y) s >= d^2``.

    ``s_x, s_y`` broadcast against the per-pair arrays (the step passes the agent's own
    scale as floats; tests pass arrays). ``gamma_x = dc_x^2``, ``gamma_y = dc_y^2`` are the
    diagonal of ``Gamma_ij`` (eq. 26), ``required_distance_m = sqrt(gamma_ij)`` (eq. 27).
    Returns ``(n_x, n_y, beta)``; see the module docstring for the proof and special cases.
    """
    gx = np.asarray(gamma_x, dtype=np.float64)
    gy = np.asarray(gamma_y, dtype=np.float64)
    d = np.asarray(required_distance_m, dtype=np.float64)
    ux = np.asarray(s_x, dtype=np.float64)
    uy = np.asarray(s_y, dtype=np.float64)
    both_zero = (ux == 0.0) & (uy == 0.0)
    ux = np.where(both_zero, 1.0, ux)
    uy = np.where(both_zero, 1.0, uy)
    norm_u = np.hypot(ux, uy)
    ux = ux / norm_u
    uy = uy / norm_u
    q = gx * ux * ux + gy * uy * uy
    null = q <= NULL_DIRECTION_REL * (gx + gy)
    if np.any(null):
        x_axis = gx >= gy
        sign_x = np.where(ux < 0.0, -1.0, 1.0)
        sign_y = np.where(uy < 0.0, -1.0, 1.0)
        ux = np.where(null, np.where(x_axis, sign_x, 0.0), ux)
        uy = np.where(null, np.where(x_axis, 0.0, sign_y), uy)
        q = gx * ux * ux + gy * uy * uy
    ax = gx * ux
    ay = gy * uy
    norm_a = np.hypot(ax, ay)  # ||Gamma u||; zero only when Gamma = 0
    degenerate = norm_a <= 0.0
    if np.any(degenerate):
        safe = np.where(degenerate, 1.0, norm_a)
        n_x = np.where(degenerate, 0.0, ax / safe)
        n_y = np.where(degenerate, 0.0, ay / safe)
        beta = np.where(degenerate, d, d * np.sqrt(q) / safe)
    else:
        n_x = ax / norm_a
        n_y = ay / norm_a
        beta = d * np.sqrt(q) / norm_a
    shape = np.broadcast_shapes(n_x.shape, n_y.shape, beta.shape)
    return (
        np.broadcast_to(n_x, shape).astype(np.float64),
        np.broadcast_to(n_y, shape).astype(np.float64),
        np.broadcast_to(beta, shape).astype(np.float64),
    )
