"""Run metrics, computed the same way for the simulator, the live monitor and `report`.

Definitions (every distance in metres, every pair i < j):

- `collisions`: the true centre distance fell below `r_i + r_j`; counted once per pair per
  entry into that state.
- `min_pair_distance_m`: minimum true centre distance over time and pairs.
- `min_pair_clearance_m`: minimum of `true distance − (r_i + r_j + ε)`: negative means the
  inter-robot clearance ε of eq. 11 was entered.
- `min_ref_bound_margin_m`: minimum of `‖p_ref,i − p_ref,j‖ − (r_i + r_j + ε + ξ√λ_ij)`: the
  planner's promise (eq. 21) evaluated on the references actually sent.
- `max_consensus_error`, `final_consensus_error`: max over pairs of `‖η_i − η_j‖` (angle
  difference wrapped to (−π, π]), over the run and at its end.
- `passed`: the scenario goal was reached (every drone's true position beyond the line).
- `obstacle_collisions`, `min_obstacle_clearance_m`: true distance to any obstacle surface
  minus the drone's radius.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from swarmform.config.models import SwarmformConfig
from swarmform.core.chance import lambda_max_2x2, required_distance_m
from swarmform.io.trace import Trace

FloatArray = NDArray[np.float64]


def consensus_errors(etas: FloatArray) -> FloatArray:
    """Per frame, max over pairs of ‖η_i − η_j‖ with wrapped angle difference; `etas` (T,N,5)."""
    diff = etas[:, :, None, :] - etas[:, None, :, :]
    diff[..., 0] = (diff[..., 0] + math.pi) % (2.0 * math.pi) - math.pi
    norms = np.sqrt(np.sum(diff * diff, axis=-1))
    result: FloatArray = norms.reshape(norms.shape[0], -1).max(axis=1)
    return result


def _pair_indices(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    upper = np.triu_indices(n, k=1)
    return upper[0], upper[1]


def chance_bound_m(
    covariance_m2: FloatArray, radii_m: FloatArray, config: SwarmformConfig
) -> FloatArray:
    """Eq. 21's required distance ``r_i + r_j + ε + ξ√λ_ij`` for every pair i < j, per frame.

    `covariance_m2` is (T,N,2,2); the result is (T,P) in `np.triu_indices` pair order.
    """
    ia, ib = _pair_indices(radii_m.shape[0])
    pair = covariance_m2[:, ia] + covariance_m2[:, ib]
    lam = lambda_max_2x2(
        pair[..., 0, 0], 0.5 * (pair[..., 0, 1] + pair[..., 1, 0]), pair[..., 1, 1]
    )
    return required_distance_m(
        radii_m[ia] + radii_m[ib], config.controller.clearance_m, config.controller.resolved_xi, lam
    )


def compute_metrics(
    trace: Trace,
    config: SwarmformConfig,
    wall_time_s: float = float("nan"),
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    data = trace.arrays()
    times_s = data["times_s"]
    n = len(trace.agent_ids)
    radii = np.array([config.swarm.agent(i).radius_m for i in trace.agent_ids])
    eps_m = config.controller.clearance_m
    ia, ib = _pair_indices(n)
    metrics: dict[str, Any] = {
        "agents": n,
        "steps": len(times_s),
        "sim_time_s": float(times_s[-1] - times_s[0]) if len(times_s) > 1 else 0.0,
        "wall_time_s": wall_time_s,
    }
    if len(times_s) == 0:
        metrics.update(collisions=0, passed=False)
        return metrics
    true_m = data["true_m"]
    if np.isnan(true_m).all():
        true_m = data["estimate_m"]
    metrics["truth_source"] = "estimate" if np.isnan(data["true_m"]).all() else "true"
    delta = true_m[:, ia, :] - true_m[:, ib, :]
    distance_m = np.hypot(delta[..., 0], delta[..., 1])  # (T,P)
    contact_m = radii[ia] + radii[ib]
    in_collision = distance_m < contact_m
    entries = in_collision[0].astype(int).sum() + (in_collision[1:] & ~in_collision[:-1]).sum()
    metrics["collisions"] = int(entries)
    metrics["min_pair_distance_m"] = float(np.nanmin(distance_m))
    metrics["min_pair_clearance_m"] = float(np.nanmin(distance_m - (contact_m + eps_m)))

    ref = data["reference_m"]
    ref_delta = ref[:, ia, :] - ref[:, ib, :]
    ref_distance_m = np.hypot(ref_delta[..., 0], ref_delta[..., 1])
    bound_m = chance_bound_m(data["covariance_m2"], radii, config)
    metrics["min_ref_bound_margin_m"] = float(np.min(ref_distance_m - bound_m))

    errors = consensus_errors(data["etas"])
    metrics["max_consensus_error"] = float(errors.max())
    metrics["final_consensus_error"] = float(errors[-1])

    obstacles = config.all_obstacles()
    if obstacles:
        centres = np.array([(o.x_m, o.y_m) for o in obstacles])
        obstacle_r = np.array([o.radius_m for o in obstacles])
        gap = true_m[:, :, None, :] - centres[None, None, :, :]
        surface_m = np.hypot(gap[..., 0], gap[..., 1]) - obstacle_r[None, None, :]
        clearance_m = surface_m - radii[None, :, None]
        hit = (clearance_m < 0.0).any(axis=2)
        metrics["obstacle_collisions"] = int(hit[0].sum() + (hit[1:] & ~hit[:-1]).sum())
        metrics["min_obstacle_clearance_m"] = float(np.nanmin(clearance_m))
    else:
        metrics["obstacle_collisions"] = 0
        metrics["min_obstacle_clearance_m"] = float("inf")

    final_eta = data["etas"][-1].mean(axis=0)
    metrics["final_eta_mean"] = [float(v) for v in final_eta]
    scales = data["etas"][:, :, 1:3]
    metrics["min_scale"] = float(scales.min())
    metrics["initial_scale"] = [float(v) for v in data["etas"][0].mean(axis=0)[1:3]]
    metrics["projection_active_fraction"] = float(data["projection_acted"].mean())
    metrics["infeasible_steps"] = int(data["infeasible"].any(axis=1).sum())

    goal = config.scenario.goal if config.scenario is not None else None
    passed_at: float | None = None
    if goal is not None and (goal.beyond_y_m is not None or goal.beyond_x_m is not None):
        ok = np.ones(len(times_s), dtype=bool)
        if goal.beyond_y_m is not None:
            ok &= (true_m[:, :, 1] > goal.beyond_y_m).all(axis=1)
        if goal.beyond_x_m is not None:
            ok &= (true_m[:, :, 0] > goal.beyond_x_m).all(axis=1)
        if ok.any():
            passed_at = float(times_s[int(np.argmax(ok))] - times_s[0])
        metrics["passed"] = bool(ok.any()) and metrics["collisions"] == 0
    else:
        metrics["passed"] = metrics["collisions"] == 0
    metrics["time_to_pass_s"] = passed_at
    if extra:
        metrics.update(extra)
    return {key: _jsonable(value) for key, value in metrics.items()}


def _jsonable(value: Any) -> Any:
    """JSON has no NaN or infinity: a non-finite number is written as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return value.item()
    return value
