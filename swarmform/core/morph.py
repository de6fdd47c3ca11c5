"""Safe shape morphs: slot assignment, straight-line blends of the base, path pairs.

A shape change replaces the base configuration ``c`` (eq. 2) by another. Switching at once
teleports every reference (issue 9 item 1: a pair planned 0.92 m apart against a bound of
4.2 m). Instead:

1. **Assignment.** Drone i takes slot ``sigma(i)`` of the new shape, ``sigma`` minimising
   ``sum_i ||S (c_i - c'_sigma(i))||^2`` (:func:`assign_slots`,
   ``scipy.optimize.linear_sum_assignment``; CAPT, Turpin, Michael & Kumar, "CAPT:
   Concurrent assignment and planning of trajectories for multiple robots", IJRR 2014).
   Optimality against swapping any two drones gives ``(S a)^T (S b) >= 0`` for every pair,
   ``a`` its start difference and ``b`` its end difference, hence along the synchronised
   straight lines ``d(tau) = (1 - tau) a + tau b``:
   ``||S d(tau)||^2 >= ||S a||^2 ||S b||^2 / (||S a||^2 + ||S b||^2)``, never zero. The same
   function assigns drones from where they are to slots (a planned join, issue 13).
2. **Blend.** The base moves along ``c(tau) = (1 - tau) c + tau c'_sigma`` (:func:`blend`;
   centred, since both ends are), so the whole formation is one straight-line morph in
   every copy of eta.
3. **Path pairs.** While blending, each pair is constrained (eqs. 25-27) at its *worst*
   point of the rest of the path, ``tau*_jk = argmin_{tau in [tau_0, 1]} ||S d_jk(tau)||``
   (closed form, :func:`path_minima`), with a buffer: :func:`path_pairs` builds those rows.
   They make the scale grow (through the controller: projected, speed-limited) until the
   whole remaining path holds, before and while the base moves; :func:`blend_rate` moves
   ``tau`` only as fast as that margin and the speed limit allow.
4. **Planned join** (issue 13). When formation flight starts (or restarts) the drones need not
   be at their slots; :func:`base_of_positions` solves eq. 2 for the base that puts each drone
   where it is under the current eta (eta itself is untouched: the neighbours' copies would
   refuse a jump of it), and a morph from that base to the base in force moves every
   reference from its drone to its slot by the same blend, path pairs and speed limit. Until
   it ends the blend need not be centred (eq. 5 holds at both ends of a shape morph, and at the
   end of a join).
5. **Refusal.** A switch whose paths bring two base points (almost) together needs an
   unbounded expansion: :func:`refusal` says why (the agents and the console agree, since
   it depends only on the geometry and the assignment).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from swarmform.core.formation import PairSet
from swarmform.core.real import floats

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

MAX_EXPANSION = 10.0
"""A morph whose straight-line paths bring some pair closer than 1/MAX_EXPANSION of the
start's smallest pair distance (base units) is refused: it would need that much more scale."""


def assign_slots(
    start_m: FloatArray, goal_m: FloatArray, scale: tuple[float, float] = (1.0, 1.0)
) -> tuple[int, ...]:
    """``sigma`` with drone i -> goal row ``sigma[i]``, minimising
    ``sum_i ||S (start_i - goal_sigma(i))||^2`` (module docstring, step 1)."""
    # Imported here: scipy.optimize is ~25 MiB and a second of start-up that only the console
    # (which plans the slots) needs; an agent merely checks the assignment it is sent.
    from scipy.optimize import linear_sum_assignment

    s = np.array(scale, dtype=np.float64)
    a = start_m * s
    b = goal_m * s
    cost = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    out = [0] * start_m.shape[0]
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        out[r] = c
    return tuple(out)


def is_permutation(assignment: Sequence[int] | None, n: int) -> bool:
    """``assignment`` is a permutation of ``0..n-1``."""
    return assignment is not None and len(assignment) == n and sorted(assignment) == list(range(n))


def assigned(goal_m: FloatArray, assignment: Sequence[int]) -> FloatArray:
    """The new base in drone order: row i is ``goal[sigma(i)]``."""
    out: FloatArray = np.asarray(goal_m, dtype=np.float64)[np.asarray(assignment, dtype=np.intp)]
    return out


def blend(start_m: FloatArray, end_m: FloatArray, tau: float) -> FloatArray:
    """``c(tau) = (1 - tau) c + tau c'`` (module docstring, step 2)."""
    if tau >= 1.0:
        return np.array(end_m, dtype=np.float64, copy=True)
    out: FloatArray = (1.0 - tau) * start_m + tau * end_m
    return out


def path_minima(
    a_x: FloatArray, a_y: FloatArray, b_x: FloatArray, b_y: FloatArray, tau0: float
) -> tuple[FloatArray, FloatArray]:
    """Per pair, ``(tau*, ||d(tau*)||)`` with ``d(tau) = (1 - tau) a + tau b`` minimised over
    ``tau in [tau0, 1]`` (``a``, ``b`` already in the metric of interest)."""
    ex, ey = b_x - a_x, b_y - a_y
    ee = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        free = np.where(ee > 0.0, -(a_x * ex + a_y * ey) / ee, tau0)
    tau = np.clip(free, tau0, 1.0)
    dx = a_x + tau * ex
    dy = a_y + tau * ey
    return tau, np.hypot(dx, dy)


def path_pairs(
    pairs: PairSet,
    start_m: FloatArray,
    end_m: FloatArray,
    scale: tuple[float, float],
    tau0: float,
    buffer_m: float,
) -> PairSet:
    """``pairs`` evaluated at each pair's worst point ``tau*`` of the path from ``tau0`` to 1
    at the current scale, with ``buffer_m`` added to each required distance (module
    docstring, step 3). Same pair order and indices as ``pairs``."""
    first, second = pairs.first, pairs.second
    ax = start_m[second, 0] - start_m[first, 0]
    ay = start_m[second, 1] - start_m[first, 1]
    bx = end_m[second, 0] - end_m[first, 0]
    by = end_m[second, 1] - end_m[first, 1]
    sx, sy = abs(scale[0]), abs(scale[1])
    tau, _ = path_minima(sx * ax, sy * ay, sx * bx, sy * by, tau0)
    return PairSet.from_differences(
        ax + tau * (bx - ax),
        ay + tau * (by - ay),
        pairs.radius_sum_m + buffer_m,
        first,
        second,
    )


def path_margin_m(
    path: PairSet, required_m: FloatArray, scale: tuple[float, float]
) -> float:
    """Smallest ``||S d_jk(tau*)|| - required_jk`` over the path pairs (``required_m`` their
    eq. 21 distances, buffer included); +inf without pairs."""
    if path.first.shape[0] == 0:
        return math.inf
    dist = np.hypot(path.dc_x_m * scale[0], path.dc_y_m * scale[1])
    return float(np.min(dist - required_m))


def blend_rate(
    start_m: FloatArray,
    end_m: FloatArray,
    scale: tuple[float, float],
    base_speed_m_s: float,
    margin_m: float,
    buffer_m: float,
) -> float:
    """d tau / dt: the base points move at most ``base_speed_m_s`` (a share of v_max: the
    true speed limit, :mod:`swarmform.core.limits`, covers the rest), scaled by
    ``clip(margin / buffer, 0, 1)`` so that the blend stops while the remaining path does
    not hold and speeds up continuously as the scale grows (every copy of eta computes
    almost the same rate, so the copies' blends stay together)."""
    move = np.hypot(
        (end_m[:, 0] - start_m[:, 0]) * scale[0], (end_m[:, 1] - start_m[:, 1]) * scale[1]
    )
    longest = float(move.max()) if move.size else 0.0
    if longest <= 0.0:
        return math.inf
    gate = min(max(margin_m / buffer_m, 0.0), 1.0) if buffer_m > 0.0 else float(margin_m >= 0.0)
    return gate * base_speed_m_s / longest


def base_of_positions(eta: FloatArray, positions_m: FloatArray) -> FloatArray:
    """Eq. 2 solved for the base, ``c_i = S^-1 R(phi)^T (q_i - t)``, row by row of
    ``positions_m`` (N,2): the start of a planned join (module docstring, step 4). It is not
    centred in general (eq. 5 holds again at the end of the join): at tau = 0 every reference
    is exactly where its drone is, with eta untouched."""
    phi, sx, sy, tx, ty = floats(eta[:5])
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    dx = positions_m[:, 0] - tx
    dy = positions_m[:, 1] - ty
    out: FloatArray = np.column_stack(
        ((cos_p * dx + sin_p * dy) / sx, (-sin_p * dx + cos_p * dy) / sy)
    )
    return out


def refusal(start_m: FloatArray, end_m: FloatArray, ids: Sequence[str]) -> str | None:
    """Why a morph from ``start_m`` to ``end_m`` (both in drone order) cannot be made safe, or
    None (module docstring, step 5)."""
    n = start_m.shape[0]
    first, second = np.triu_indices(n, k=1)
    ax = start_m[second, 0] - start_m[first, 0]
    ay = start_m[second, 1] - start_m[first, 1]
    bx = end_m[second, 0] - end_m[first, 0]
    by = end_m[second, 1] - end_m[first, 1]
    tau, dist = path_minima(ax, ay, bx, by, 0.0)
    start_min = float(np.min(np.hypot(ax, ay)))
    worst = int(np.argmin(dist))
    if float(dist[worst]) * MAX_EXPANSION < start_min:
        j, k = ids[int(first[worst])], ids[int(second[worst])]
        return (
            f"the paths of {j} and {k} meet at {float(tau[worst]):.0%} of the morph "
            f"(separation {float(dist[worst]):.3g} of a base spacing {start_min:.3g})"
        )
    return None
