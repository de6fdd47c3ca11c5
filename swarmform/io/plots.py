"""Figures like the paper's: trajectories (Fig. 5/7), pair distances against the bound
(Fig. 6/12) and parameters over time (Fig. 11). matplotlib with the Agg backend (no screen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from swarmform.config.models import ETA_FIELDS, SwarmformConfig
from swarmform.io.metrics import chance_bound_m
from swarmform.io.trace import Trace


def write_plots(trace: Trace, config: SwarmformConfig, out_dir: Path) -> list[Path]:
    """Write trajectories.png, distances.png and parameters.png into `out_dir`."""
    data = trace.arrays()
    if len(data["times_s"]) == 0:
        return []
    times_s = data["times_s"] - data["times_s"][0]
    ids = trace.agent_ids
    n = len(ids)
    positions = data["true_m"]
    label = "true"
    if np.isnan(positions).all():
        positions, label = data["estimate_m"], "estimated"
    paths: list[Path] = []

    fig, ax = plt.subplots(figsize=(7, 7))
    for obstacle in config.all_obstacles():
        ax.add_patch(Circle((obstacle.x_m, obstacle.y_m), obstacle.radius_m, color="k"))
    for i, agent_id in enumerate(ids):
        ax.plot(positions[:, i, 0], positions[:, i, 1], lw=1.2, label=f"{agent_id} ({label})")
        ax.plot(data["reference_m"][:, i, 0], data["reference_m"][:, i, 1], "--", lw=0.6, alpha=0.6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(f"{n}-drone formation trajectories (dashed: references)")
    if n <= 16:
        ax.legend(fontsize="small", loc="best")
    fig.tight_layout()
    paths.append(out_dir / "trajectories.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    ia, ib = np.triu_indices(n, k=1)
    radii = np.array([config.swarm.agent(i).radius_m for i in ids])
    bound_m = chance_bound_m(data["covariance_m2"], radii, config)
    delta = positions[:, ia, :] - positions[:, ib, :]
    distance_m = np.hypot(delta[..., 0], delta[..., 1])
    fig, ax = plt.subplots(figsize=(9, 5))
    shown = range(len(ia)) if len(ia) <= 12 else np.argsort(distance_m.min(axis=0))[:12]
    for p in shown:
        ax.plot(times_s, distance_m[:, p], lw=1.0, label=f"d({ids[ia[p]]},{ids[ib[p]]})")
    ax.plot(times_s, bound_m.min(axis=1), "k--", lw=1.2, label="bound r_i+r_j+ε+ξ√λ_ij (min)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("inter-robot distance (m)")
    ax.set_title("Inter-robot distances against the chance-constraint bound")
    ax.legend(fontsize="x-small", ncol=2)
    fig.tight_layout()
    paths.append(out_dir / "distances.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(5, 1, figsize=(9, 9), sharex=True)
    for k, name in enumerate(ETA_FIELDS):
        for i, agent_id in enumerate(ids[:16]):
            axes[k].plot(times_s, data["etas"][:, i, k], lw=0.9, label=agent_id)
        axes[k].set_ylabel(name)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("Formation parameters η of every agent's copy")
    if n <= 8:
        axes[0].legend(fontsize="x-small", ncol=n)
    fig.tight_layout()
    paths.append(out_dir / "parameters.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
