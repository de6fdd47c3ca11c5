"""Sweeps: the smoke experiment end to end, resume, failed and crashed runs, Dask."""

from __future__ import annotations

import copy
import csv
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from swarmform.apps.cli import main
from swarmform.experiment.runner import run_one, run_sweep
from swarmform.experiment.spec import RunSpec, load_experiment

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "experiments" / "smoke.toml"


def short_runs(count: int, duration_s: float = 4.0) -> tuple[RunSpec, ...]:
    runs = load_experiment(SMOKE).runs[:count]
    out = []
    for run in runs:
        mapping = copy.deepcopy(run.config_mapping)
        mapping["scenario"]["duration_s"] = duration_s
        out.append(replace(run, config_mapping=mapping, plots=False))
    return tuple(out)


def failing_run(run: RunSpec, out_root: str) -> dict[str, Any]:
    """Module level so a spawned worker can import it: run 1 raises, run 2 kills its process."""
    if run.run_id.endswith("seed2") and "delay0_" in run.run_id + "_":
        raise RuntimeError("deliberate failure")
    return run_one(run, out_root)


def crashing_run(run: RunSpec, out_root: str) -> dict[str, Any]:
    if run.run_id == "loss0_delay300__n4__seed1":
        os._exit(3)
    return run_one(run, out_root)


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.slow
def test_smoke_experiment_writes_results_heatmaps_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "smoke"
    assert main(["experiment", str(SMOKE), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    rows = read_rows(out / "results.csv")
    assert len(rows) == 10 and {r["status"] for r in rows} == {"ok"}
    for column in (
        "loss_pct",
        "delay_ms",
        "seed",
        "size",
        "min_pair_clearance_m",
        "max_consensus_error",
        "min_ref_bound_margin_m",
        "collisions",
        "messages_delivered",
        "messages_dropped",
        "mean_neighbour_age_s",
        "time_to_pass_s",
        "passed",
    ):
        assert column in rows[0], column
    by_id = {r["run_id"]: r for r in rows}
    clean = by_id["loss0_delay0__n4__seed1"]
    lossy = by_id["loss80_delay300__n4__seed1"]
    assert int(clean["messages_dropped"]) == 0
    assert float(lossy["delivered_fraction"]) == pytest.approx(0.2, abs=0.05)
    age_s = float(lossy["mean_neighbour_data_age_s"])
    assert age_s > float(clean["mean_neighbour_data_age_s"]) + 0.2
    for stem in ("min_clearance", "bound_margin", "consensus_error", "collisions", "reasons"):
        assert (out / f"{stem}.png").stat().st_size > 5_000
    assert {r["reason"] for r in rows} <= {"passed", "passed, ε entered", "stalled", "timeout"}
    # A figure per cell where some run did not simply pass, none where every run did.
    cells: dict[str, set[str]] = {}
    for row in rows:
        cells.setdefault(row["run_id"].rsplit("__seed", 1)[0], set()).add(row["reason"])
    assert by_id["loss0_delay0__n4__seed1"]["reason"] == "passed"
    assert any(reasons != {"passed"} for reasons in cells.values()), cells
    for cell, reasons in cells.items():
        figure = out / "cells" / f"{cell}.png"
        if reasons == {"passed"}:
            assert not figure.exists(), cell
        else:
            assert figure.stat().st_size > 5_000, cell
    assert (out / "runs/loss0_delay0__n4__seed1/trajectories.png").exists()
    assert not (out / "runs/loss0_delay0__n4__seed2/trajectories.png").exists()
    summary = (out / "summary.md").read_text()
    assert "| 80 |" in summary and "| bursty | 4 |" in summary

    # --resume: nothing reruns; a run whose result vanished does.
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    (out / "runs/bursty__n4__seed2/result.json").unlink()
    assert main(["experiment", str(SMOKE), "--out", str(out), "--resume", "--quiet"]) == 0
    after = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    changed = sorted(p.parent.name for p in after if after[p] != stamps.get(p))
    assert changed == ["bursty__n4__seed2"]
    assert len(read_rows(out / "results.csv")) == 10


def test_a_failing_run_is_recorded_with_its_traceback_and_the_sweep_goes_on(
    tmp_path: Path,
) -> None:
    runs = short_runs(3)
    outcome = run_sweep(
        runs, tmp_path, executor="thread", workers=2, progress=False, run_fn=failing_run
    )
    status = {r["run_id"]: r["status"] for r in outcome.rows}
    assert status == {
        "loss0_delay0__n4__seed1": "ok",
        "loss0_delay0__n4__seed2": "failed",
        "loss0_delay300__n4__seed1": "ok",
    }
    assert outcome.failed == 1
    failed = next(r for r in outcome.rows if r["status"] == "failed")
    assert "deliberate failure" in failed["error"]
    log = (tmp_path / "runs/loss0_delay0__n4__seed2/log.txt").read_text()
    assert "deliberate failure" in log
    # run_one itself never raises: a broken scenario becomes a failed row with a traceback.
    broken = replace(runs[0], config_mapping={"swarm": {"agents": []}})
    row = run_one(broken, str(tmp_path / "b"))
    assert (
        row["status"] == "failed"
        and "Traceback" in (tmp_path / "b/runs" / broken.run_id / "log.txt").read_text()
    )


@pytest.mark.slow
def test_a_crashed_worker_process_is_recorded_and_the_others_finish(tmp_path: Path) -> None:
    runs = short_runs(3)
    outcome = run_sweep(
        runs, tmp_path, executor="process", workers=2, progress=False, run_fn=crashing_run
    )
    status = {r["run_id"]: r["status"] for r in outcome.rows}
    assert status["loss0_delay300__n4__seed1"] == "crashed"
    assert status["loss0_delay0__n4__seed1"] == "ok"
    assert status["loss0_delay0__n4__seed2"] == "ok"
    result = json.loads((tmp_path / "runs/loss0_delay300__n4__seed1/result.json").read_text())
    assert result["status"] == "crashed"


@pytest.mark.slow
@pytest.mark.integration
def test_dask_local_cluster_gives_the_same_rows_as_threads(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    runs = short_runs(2)
    dask = run_sweep(runs, tmp_path / "dask", executor="dask", workers=1, progress=False)
    threads = run_sweep(runs, tmp_path / "thr", executor="thread", workers=1, progress=False)
    assert [r["status"] for r in dask.rows] == ["ok", "ok"]
    for a, b in zip(dask.rows, threads.rows, strict=True):
        assert a["min_pair_clearance_m"] == b["min_pair_clearance_m"]  # deterministic per seed
        assert a["messages_delivered"] == b["messages_delivered"]


AS_FOREGROUND_JOB = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "sys.argv[0] = 'swarmform'; runpy.run_module('swarmform.apps.cli', run_name='__main__')"
)
"""`swarmform` as a terminal's foreground job, whose Ctrl-C raises KeyboardInterrupt: a shell
starts a background job (`make test &`, a CI runner's `cmd &`) with SIGINT ignored, and an
ignored SIGINT is inherited across exec, so the CLI started from such a test run would ignore
the test's Ctrl-C (correctly: that is what the shell asked for) and finish every run."""


@pytest.mark.slow
def test_ctrl_c_writes_what_finished_and_says_how_to_resume(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    argv = [sys.executable, "-c", AS_FOREGROUND_JOB, "experiment", str(SMOKE)]
    process = subprocess.Popen(
        [*argv, "--out", str(out), "--workers", "1", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    deadline_s = time.monotonic() + 180.0
    while not list(out.glob("runs/*/result.json")):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline_s, "no run finished"
        time.sleep(0.1)
    os.killpg(process.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole process group
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr.decode()[-2000:]
    finished = {p.parent.name for p in out.glob("runs/*/result.json")}
    rows = read_rows(out / "results.csv")
    assert {r["run_id"] for r in rows} == finished
    assert 1 <= len(rows) < 10
    assert "--resume" in stderr.decode()
    assert "Interrupted" in (out / "summary.md").read_text()
