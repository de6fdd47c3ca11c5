"""Figures like the paper's: trajectories (Fig. 5/7), pair distances against the bound
(Fig. 6/12) and parameters over time (Fig. 11). matplotlib with the Agg backend (no screen).

What makes them readable at a glance (decisions):

- every drone has its own colour (`palette.agent_colours`: no repeat up to 64); its reference
  is drawn *over* its true track, dashed and darker, so both stay visible where they coincide;
  start (○) and end (■) markers, the goal line, and the formation's outline (convex hull of
  the drones) at a few snapshots with their times;
- a swarm has N(N−1)/2 pairs, too many to colour: only the pairs that came closest to their
  bound (`worst_pairs`) get a colour and a label, the others are thin grey lines;
- operator events (commands, shape changes, rate changes: `PlotEvent`, by default the
  scenario's script) are vertical lines on the time plots and labelled dots on the map;
- φ is shown in degrees, as the operator console shows it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle
from numpy.typing import NDArray

from swarmform.config.models import ETA_FIELDS, GoalConfig, ScriptStep, SwarmformConfig
from swarmform.io.metrics import chance_bound_m
from swarmform.io.outline import outline
from swarmform.io.palette import agent_colours
from swarmform.io.trace import Trace, TraceArrays

FloatArray = NDArray[np.float64]

COLOURED_PAIRS = 6
"""Pairs drawn in colour on the distance plot (the closest to their bound); the rest grey."""

SNAPSHOTS = 5
"""Formation outlines drawn on the trajectory map (evenly spaced in time, ends included)."""

ETA_LABELS = {"phi": "φ (°)", "s_x": "s_x", "s_y": "s_y", "t_x": "t_x (m)", "t_y": "t_y (m)"}


@dataclass(frozen=True)
class PlotEvent:
    """Something the operator did at `t_s` (seconds on the trace's time axis)."""

    t_s: float
    label: str


def events_from_script(steps: Sequence[ScriptStep]) -> list[PlotEvent]:
    """The script's steps as events: commands by name, rates as `ṫ_y=1`, shapes by name."""
    events = []
    for step in steps:
        parts = []
        if step.command == "shape":
            parts.append(f"shape {step.shape}")
        elif step.command is not None:
            parts.append(step.command)
        if step.rate is not None:
            rate = step.rate.as_tuple()
            moved = [f"{name}'={v:g}" for name, v in zip(ETA_FIELDS, rate, strict=True) if v]
            parts.append(",".join(moved) if moved else "rate 0")
            if not step.deadman:
                parts.append("(deadman off)")
        events.append(PlotEvent(step.at_s, " ".join(parts)))
    return events


def default_events(config: SwarmformConfig) -> list[PlotEvent]:
    return events_from_script(config.scenario.step) if config.scenario is not None else []


def _positions(data: TraceArrays) -> tuple[FloatArray, str]:
    if np.isnan(data["true_m"]).all():
        return data["estimate_m"], "estimated"
    return data["true_m"], "true"


def _first_last_finite(track: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
    finite = np.flatnonzero(np.isfinite(track).all(axis=1))
    if finite.size == 0:
        return None, None
    return track[finite[0]], track[finite[-1]]


def _centre(positions: FloatArray) -> FloatArray:
    """The mean known position per frame (NaN where none is known), without warnings."""
    known: NDArray[np.bool_] = np.asarray(np.isfinite(positions).all(axis=-1))
    count = known.sum(axis=1)
    total = np.where(known[..., None], positions, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre: FloatArray = total / count[:, None]
    return centre


def draw_goal(ax: Axes, goal: GoalConfig | None) -> None:
    if goal is None:
        return
    if goal.beyond_y_m is not None:
        ax.axhline(goal.beyond_y_m, color="tab:green", ls="-.", lw=1.2, label="goal line")
    if goal.beyond_x_m is not None:
        ax.axvline(goal.beyond_x_m, color="tab:green", ls="-.", lw=1.2, label="goal line")


def merge_events(events: Sequence[PlotEvent], within_s: float) -> list[PlotEvent]:
    """Events closer than `within_s` to the previous one share its mark: labels joined."""
    merged: list[PlotEvent] = []
    for event in sorted(events, key=lambda e: e.t_s):
        if merged and event.t_s - merged[-1].t_s < within_s:
            merged[-1] = PlotEvent(merged[-1].t_s, f"{merged[-1].label}; {event.label}")
        else:
            merged.append(event)
    return merged


def draw_events(ax: Axes, events: Sequence[PlotEvent], t_max_s: float) -> None:
    """Vertical lines at the events, labelled along the top edge."""
    for event in merge_events(events, 0.02 * t_max_s):
        if not 0.0 <= event.t_s <= t_max_s:
            continue
        ax.axvline(event.t_s, color="0.35", lw=0.8, ls=":", zorder=1)
        ax.annotate(
            event.label,
            (event.t_s, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, -2),
            textcoords="offset points",
            rotation=90,
            va="top",
            ha="left",
            fontsize=6,
            color="0.25",
        )


def draw_trajectories(
    ax: Axes,
    trace: Trace,
    config: SwarmformConfig,
    events: Sequence[PlotEvent] = (),
    data: TraceArrays | None = None,
) -> None:
    """Obstacles, goal line, formation outlines, tracks with their references, markers."""
    data = trace.arrays() if data is None else data
    times_s = data["times_s"] - data["times_s"][0]
    positions, label = _positions(data)
    ids = trace.agent_ids
    colours = agent_colours(len(ids))
    for obstacle in config.all_obstacles():
        ax.add_patch(Circle((obstacle.x_m, obstacle.y_m), obstacle.radius_m, color="0.2", zorder=2))
    draw_goal(ax, config.scenario.goal if config.scenario is not None else None)
    for k in np.unique(np.linspace(0, len(times_s) - 1, SNAPSHOTS).round().astype(int)):
        ring = outline(positions[k])
        if ring is None:
            continue
        ax.fill(ring[:, 0], ring[:, 1], color="0.5", alpha=0.08, zorder=0)
        ax.plot(ring[:, 0], ring[:, 1], color="0.55", lw=0.9, zorder=1)
        ax.annotate(
            f"t={times_s[k]:.0f} s",
            (float(np.nanmax(ring[:, 0])), float(np.nanmean(ring[:, 1]))),
            xytext=(3, 0),
            textcoords="offset points",
            fontsize=6,
            color="0.35",
        )
    for i, agent_id in enumerate(ids):
        colour = colours[i]
        ax.plot(positions[:, i, 0], positions[:, i, 1], color=colour, lw=2.2, alpha=0.45, zorder=3)
        ax.plot(
            data["reference_m"][:, i, 0],
            data["reference_m"][:, i, 1],
            color=colour,
            lw=0.9,
            ls=(0, (4, 2)),
            zorder=4,
            label=agent_id,
        )
        start, end = _first_last_finite(positions[:, i])
        if start is not None and end is not None:
            ax.plot(*start, "o", ms=5, mfc="white", mec=colour, mew=1.5, zorder=5)
            ax.plot(*end, "s", ms=5, color=colour, zorder=5)
    centre = _centre(positions)
    for event in merge_events(events, 0.02 * float(times_s[-1])):
        k = int(np.searchsorted(times_s, event.t_s))
        if k >= len(times_s) or not np.isfinite(centre[k]).all():
            continue
        ax.plot(*centre[k], "D", ms=4, color="0.2", zorder=6)
        ax.annotate(event.label, centre[k], xytext=(4, 2), textcoords="offset points", fontsize=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(
        f"{len(ids)}-drone formation: {label} tracks (wide), references (dashed),"
        " ○ start ■ end, grey: outline",
        fontsize=8,
    )


def pair_distances(
    data: TraceArrays, trace: Trace, config: SwarmformConfig
) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
    """(ia, ib, distance (T,P), eq. 21 bound (T,P), contact r_i + r_j (P,)) for pairs i < j."""
    positions, _ = _positions(data)
    n = len(trace.agent_ids)
    ia, ib = np.triu_indices(n, k=1)
    radii = np.array([config.swarm.agent(i).radius_m for i in trace.agent_ids])
    bound_m = chance_bound_m(data["covariance_m2"], radii, config)
    delta = positions[:, ia, :] - positions[:, ib, :]
    return ia, ib, np.hypot(delta[..., 0], delta[..., 1]), bound_m, radii[ia] + radii[ib]


def worst_pairs(distance_m: FloatArray, bound_m: FloatArray, count: int) -> list[int]:
    """The `count` pairs whose distance came closest to (or furthest below) their bound."""
    margin = distance_m - bound_m
    worst = np.where(np.isnan(margin), np.inf, margin).min(axis=0)
    return [int(p) for p in np.argsort(worst, kind="stable")[:count]]


def draw_distances(
    ax: Axes,
    trace: Trace,
    config: SwarmformConfig,
    events: Sequence[PlotEvent] = (),
    data: TraceArrays | None = None,
) -> None:
    """Pair distances: the closest pairs in colour, the others grey; bound and contact lines."""
    data = trace.arrays() if data is None else data
    times_s = data["times_s"] - data["times_s"][0]
    ids = trace.agent_ids
    ia, ib, distance_m, bound_m, contact_m = pair_distances(data, trace, config)
    shown = worst_pairs(distance_m, bound_m, COLOURED_PAIRS) if len(ia) else []
    others = [p for p in range(len(ia)) if p not in shown]
    for n_drawn, p in enumerate(others):
        ax.plot(
            times_s,
            distance_m[:, p],
            color="0.75",
            lw=0.6,
            zorder=1,
            label=f"other {len(others)} pairs" if n_drawn == 0 else None,
        )
    pair_colours = plt.get_cmap("tab10").colors  # type: ignore[attr-defined]
    for k, p in enumerate(shown):
        ax.plot(
            times_s,
            distance_m[:, p],
            color=pair_colours[k % 10],
            lw=1.2,
            zorder=3,
            label=f"d({ids[ia[p]]},{ids[ib[p]]})",
        )
    if len(ia):
        ax.fill_between(
            times_s,
            float(contact_m.max()),
            bound_m.min(axis=1),
            color="tab:red",
            alpha=0.07,
            lw=0,
            label="inside the bound: ε + ξ√λ entered",
        )
        ax.plot(
            times_s,
            bound_m.min(axis=1),
            "k--",
            lw=1.3,
            zorder=4,
            label="bound r_i+r_j+ε+ξ√λ_ij (min over pairs)",
        )
        ax.axhline(float(contact_m.max()), color="tab:red", lw=1.0, ls=":", label="contact r_i+r_j")
    draw_events(ax, events, float(times_s[-1]) if len(times_s) else 0.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("inter-robot distance (m)")
    ax.legend(fontsize="x-small", ncol=2, loc="upper right")


def draw_parameters(
    axes: Sequence[Axes],
    trace: Trace,
    events: Sequence[PlotEvent] = (),
    data: TraceArrays | None = None,
) -> None:
    """Every agent's η copy, one axis per parameter; φ in degrees."""
    data = trace.arrays() if data is None else data
    times_s = data["times_s"] - data["times_s"][0]
    ids = trace.agent_ids
    colours = agent_colours(len(ids))
    for k, name in enumerate(ETA_FIELDS):
        values = data["etas"][:, :, k]
        if name == "phi":
            values = np.degrees(values)
        for i, agent_id in enumerate(ids):
            axes[k].plot(times_s, values[:, i], lw=0.9, color=colours[i], label=agent_id)
        axes[k].set_ylabel(ETA_LABELS[name])
        draw_events(axes[k], events if k == 0 else [], float(times_s[-1]))
        for event in events:
            if k:
                axes[k].axvline(event.t_s, color="0.35", lw=0.8, ls=":", zorder=1)
    axes[-1].set_xlabel("t (s)")


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_plots(
    trace: Trace,
    config: SwarmformConfig,
    out_dir: Path,
    events: Sequence[PlotEvent] | None = None,
) -> list[Path]:
    """Write trajectories.png, distances.png and parameters.png into `out_dir`.

    `events` default to the scenario's script (its times are the trace's for the in-process
    simulator; a monitor's trace starts when every agent has spoken, so there they are close).
    """
    data = trace.arrays()
    if len(data["times_s"]) == 0:
        return []
    events = default_events(config) if events is None else events
    n = len(trace.agent_ids)
    paths: list[Path] = []

    fig, ax = plt.subplots(figsize=(7, 7))
    draw_trajectories(ax, trace, config, events, data)
    if n <= 8:
        ax.legend(fontsize="x-small", loc="best")
    elif n <= 20:  # beside the map, not over the start
        ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    paths.append(_save(fig, out_dir / "trajectories.png"))

    fig, ax = plt.subplots(figsize=(9, 5))
    draw_distances(ax, trace, config, events, data)
    ax.set_title("Inter-robot distances against the chance-constraint bound (eq. 21)")
    paths.append(_save(fig, out_dir / "distances.png"))

    fig, axes = plt.subplots(5, 1, figsize=(9, 9), sharex=True)
    draw_parameters(list(axes), trace, events, data)
    axes[0].set_title("Formation parameters η of every agent's copy")
    if n <= 20:
        axes[0].legend(fontsize="x-small", ncol=min(n, 10), loc="best")
    paths.append(_save(fig, out_dir / "parameters.png"))
    return paths


COMPARISON_STYLES = ("-", (0, (5, 2)), (0, (1, 1.5)), (0, (6, 2, 1, 2)))
"""Line style per compared run (solid, dashed, dotted, dash-dot), colour per drone."""


def write_comparison_plots(
    traces: Mapping[str, Trace],
    config: SwarmformConfig,
    out_dir: Path,
    events: Sequence[PlotEvent] = (),
) -> list[Path]:
    """Overlaid figures of the same flight flown several ways (e.g. recorded and what-if):
    `comparison_trajectories.png` (every run's true tracks, one line style per run, one
    colour per drone) and `comparison_distances.png` (each run's minimum pair distance
    against the bound, and its consensus error)."""
    from swarmform.io.metrics import consensus_errors

    out_dir.mkdir(parents=True, exist_ok=True)
    named = [(name, trace, trace.arrays()) for name, trace in traces.items() if len(trace)]
    if not named:
        return []
    fig, ax = plt.subplots(figsize=(7, 7))
    for obstacle in config.all_obstacles():
        ax.add_patch(
            Circle((obstacle.x_m, obstacle.y_m), obstacle.radius_m, color="0.2", zorder=2)
        )
    draw_goal(ax, config.scenario.goal if config.scenario is not None else None)
    for k, (_, trace, data) in enumerate(named):
        positions, _ = _positions(data)
        colours = agent_colours(len(trace.agent_ids))
        style = COMPARISON_STYLES[k % len(COMPARISON_STYLES)]
        for i in range(len(trace.agent_ids)):
            ax.plot(
                positions[:, i, 0],
                positions[:, i, 1],
                color=colours[i],
                ls=style,
                lw=1.4,
                zorder=3 + k,
            )
            _, end = _first_last_finite(positions[:, i])
            if end is not None:
                ax.plot(*end, "s", ms=4, color=colours[i], zorder=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title("Same operator inputs: " + " vs ".join(n for n, _, _ in named), fontsize=9)
    for k, (name, _, _) in enumerate(named):
        ax.plot([], [], color="0.2", ls=COMPARISON_STYLES[k % len(COMPARISON_STYLES)], label=name)
    ax.legend(fontsize="small", loc="best")
    paths = [_save(fig, out_dir / "comparison_trajectories.png")]

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    t_max_s = 0.0
    for k, (name, trace, data) in enumerate(named):
        times_s = data["times_s"] - data["times_s"][0]
        t_max_s = max(t_max_s, float(times_s[-1]))
        style = COMPARISON_STYLES[k % len(COMPARISON_STYLES)]
        _, _, distance_m, bound_m, _ = pair_distances(data, trace, config)
        with np.errstate(all="ignore"):
            closest = np.where(np.isnan(distance_m), np.inf, distance_m).min(axis=1)
        closest[~np.isfinite(closest)] = np.nan
        top.plot(times_s, closest, color=f"C{k}", ls=style, lw=1.3, label=f"{name}: min distance")
        top.plot(times_s, bound_m.min(axis=1), color=f"C{k}", ls=":", lw=0.9)
        bottom.plot(times_s, consensus_errors(data["etas"]), color=f"C{k}", ls=style, label=name)
    top.plot([], [], color="0.3", ls=":", label="bound r_i+r_j+ε+ξ√λ_ij (min)")
    draw_events(top, events, t_max_s)
    top.set_ylabel("closest pair distance (m)")
    top.legend(fontsize="x-small", loc="upper right")
    bottom.set_ylabel("consensus error max ‖η_i − η_j‖")
    bottom.set_xlabel("t (s)")
    bottom.legend(fontsize="x-small", loc="upper right")
    paths.append(_save(fig, out_dir / "comparison_distances.png"))
    return paths
