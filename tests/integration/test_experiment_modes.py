"""The same link profile gives statistically the same results in `inproc` and `processes`.

A small grid — a clean and a lossy/delayed profile on a 14 s corridor approach — flown with
6 seeds in process (cheap) and 2 seeds with the real launcher (agent processes on Zenoh, each
applying the profile on its receive side). For each metric the launched runs' mean must fall
within the in-process seeds' mean ± 3 standard deviations, widened by a floor for what only real
processes have: the monitor samples unsynchronised agents, so two agents' η, references and
positions are read up to one tick apart (at the commanded 1.5 m/s that is ~0.15 m per drone,
~0.3 m per pair; consensus error and distances read that much off), and process start-up
skews when each agent receives the operator's commands. The profiles must also be told apart in both
modes, so an emulation silently not applied in one mode fails the test.
"""

from __future__ import annotations

import statistics
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from swarmform.experiment.runner import run_sweep
from swarmform.experiment.spec import load_experiment
from swarmform.experiment.tomlout import dumps

ROOT = Path(__file__).resolve().parents[2]
FLOORS = {
    "delivered_fraction": 0.03,
    "max_consensus_error": 0.35,
    "min_pair_clearance_m": 0.6,
    "min_ref_bound_margin_m": 0.6,
    "collisions": 0.0,
}


def short_corridor(tmp_path: Path) -> Path:
    data = tomllib.loads((ROOT / "configs/scenarios/corridor.toml").read_text())
    data["swarm"]["initial_eta"] = [0.0, 10.0, 10.0, 0.0, 10.0]  # start 10 m closer
    data["scenario"]["duration_s"] = 14.0
    data["scenario"]["step"][1]["rate"] = {"t_y": 1.5}
    path = tmp_path / "short.toml"
    path.write_text(dumps(data))
    return path


def by_profile(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        assert row["status"] == "ok", row.get("error")
        out.setdefault(row["profile"], []).append(row)
    return out


@pytest.mark.integration
@pytest.mark.slow
def test_inproc_and_processes_agree_on_a_small_grid(tmp_path: Path) -> None:
    short_corridor(tmp_path)
    (tmp_path / "exp.toml").write_text(
        'name = "modes"\nscenario = "short.toml"\nseeds = [1, 2, 3, 4, 5, 6]\nplots = "none"\n'
        '[[profile]]\nname = "clean"\nnetem = ""\n'
        '[[profile]]\nname = "lossy"\nnetem = "loss random 30% delay 150ms 20ms"\n'
    )
    runs = load_experiment(tmp_path / "exp.toml").runs
    inproc = by_profile(
        run_sweep(runs, tmp_path / "inproc", executor="thread", workers=1, progress=False).rows
    )
    launched = tuple(
        replace(r, mode="processes", params={**r.params, "mode": "processes"})
        for r in runs
        if r.seed in (1, 2)
    )
    processes = by_profile(
        run_sweep(launched, tmp_path / "proc", executor="thread", workers=2, progress=False).rows
    )
    report = []
    for profile, rows in inproc.items():
        real = processes[profile]
        assert len(real) == 2
        for metric, floor in FLOORS.items():
            values = [float(r[metric]) for r in rows]
            mean, spread = statistics.fmean(values), statistics.stdev(values)
            got = statistics.fmean(float(r[metric]) for r in real)
            report.append(f"{profile} {metric}: inproc {mean:.3f}±{spread:.3f} processes {got:.3f}")
            assert abs(got - mean) <= 3.0 * spread + floor, "\n".join(report)
    print("\n".join(report))
    # The profiles are told apart in both modes.
    for results in (inproc, processes):
        assert min(float(r["delivered_fraction"]) for r in results["clean"]) > 0.98
        lossy = [float(r["delivered_fraction"]) for r in results["lossy"]]
        assert all(0.64 < f < 0.76 for f in lossy), lossy
        assert max(float(r["mean_neighbour_age_s"]) for r in results["clean"]) < min(
            float(r["mean_neighbour_age_s"]) for r in results["lossy"]
        )
