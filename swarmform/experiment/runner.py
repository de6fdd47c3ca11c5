"""Fly one run of an experiment, and sweep many of them in parallel.

`run_one` is a top-level function of picklable arguments, so any `concurrent.futures`
executor can run it: a process pool (default, one run per core), a thread pool (enough for
`processes` mode, whose work happens in the launched subprocesses), or a Dask `distributed`
client's executor for sweeps larger than one machine. It never raises: a failing run returns a
row with `status = "failed"` and the traceback, which is also written to the run's `log.txt`.

Run directory layout (`OUT/runs/<run_id>/`): `run.json` (parameters), `metrics.json`,
`trace.csv`, figures (when enabled), `log.txt` on failure; in `processes` mode also the
generated `scenario.toml`, `netem.toml`, the launcher's `logs/` and `run.mcap`.
`result.json` is written last, by the driver, and is what `--resume` looks for.

Operator link (decision): in both modes the operator's script reaches the agents as real
messages, and the profile both modes fly keeps the operator → agent link clean (a
`[[link]] src = "operator"` override, added to every schedule phase too, by
`processes_profile`). Both modes then degrade exactly the same thing: the agent ↔ agent state
links.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from swarmform.config.models import SwarmformConfig
from swarmform.experiment.results import cell_id, progress_metrics, run_reason
from swarmform.experiment.spec import RunSpec
from swarmform.experiment.tomlout import dumps

ExecutorKind = Literal["process", "thread", "dask"]
RunFn = Callable[[RunSpec, str], dict[str, Any]]

OPERATOR_LINK_OVERRIDE = {"src": "operator", "dst": "*", "spec": ""}


def run_dir_of(out_root: Path, run: RunSpec) -> Path:
    return out_root / "runs" / run.run_id


def run_one(run: RunSpec, out_root: str) -> dict[str, Any]:
    """Fly `run`; the results.csv row (parameters, status, metrics, timings). Never raises."""
    run_dir = run_dir_of(Path(out_root), run)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "run.json").write_text(
        json.dumps({"params": run.params, "netem_profile": run.profile_mapping}, indent=2) + "\n",
        encoding="utf-8",
    )
    started_s = time.perf_counter()
    try:
        if run.mode == "inproc":
            metrics = _run_inproc(run, run_dir)
        else:
            metrics = _run_processes(run, run_dir)
        status, error = "ok", ""
    except Exception as exc:
        metrics = {}
        status, error = "failed", f"{type(exc).__name__}: {exc}"
        (run_dir / "log.txt").write_text(traceback.format_exc(), encoding="utf-8")
    if status == "ok":
        metrics.update(_progress(run, run_dir))
    row = {
        **run.params,
        "status": status,
        "error": error,
        "run_wall_time_s": time.perf_counter() - started_s,
        **metrics,
    }
    row["reason"] = run_reason(row)
    return row


def _progress(run: RunSpec, run_dir: Path) -> dict[str, Any]:
    """Goal progress and final speed from the run's trace (what tells stalled from timeout)."""
    from swarmform.config.loader import config_from_mapping
    from swarmform.io.trace import read_trace_csv

    path = run_dir / "trace.csv"
    if not path.exists():
        return {}
    try:
        config = config_from_mapping(run.config_mapping, run.run_id)
        goal = config.scenario.goal if config.scenario is not None else None
        return progress_metrics(read_trace_csv(path), goal)
    except Exception as exc:  # a row without progress beats a run without a row
        return {"progress_error": f"{type(exc).__name__}: {exc}"}


def _run_inproc(run: RunSpec, run_dir: Path) -> dict[str, Any]:
    from swarmform.config.loader import config_from_mapping
    from swarmform.experiment.exchange import EmulatedExchange, phases_for
    from swarmform.netem import NetworkEmulator, profile_from_mapping
    from swarmform.sim.harness import run_scenario

    config = config_from_mapping(run.config_mapping, run.run_id)
    # The same profile as a launched run: the operator link stays clean (module doc).
    profile = profile_from_mapping(processes_profile(run.profile_mapping), run.run_id)
    exchange = EmulatedExchange(
        config.swarm.agent_ids,
        NetworkEmulator(profile, run.seed),
        phases_for(config.swarm.agent_ids, config.controller.dt_s, run.seed)
        if run.tick_phases
        else None,
    )
    result = run_scenario(config, run_dir, exchange=exchange, plots=run.plots, seed=run.seed)
    return dict(result.metrics)


def processes_profile(profile_mapping: dict[str, Any]) -> dict[str, Any]:
    """The profile for the launcher: the same, with a clean operator link (module doc)."""
    data = json.loads(json.dumps(profile_mapping))
    data["link"] = [*data.get("link", []), dict(OPERATOR_LINK_OVERRIDE)]
    for phase in data.get("schedule", []):
        if "link" in phase:
            phase["link"] = [*phase["link"], dict(OPERATOR_LINK_OVERRIDE)]
    return data  # type: ignore[no-any-return]


def _run_processes(run: RunSpec, run_dir: Path) -> dict[str, Any]:
    scenario = run_dir / "scenario.toml"
    scenario.write_text(dumps(run.config_mapping), encoding="utf-8")
    netem = run_dir / "netem.toml"
    netem.write_text(dumps(processes_profile(run.profile_mapping)), encoding="utf-8")
    recording = run_dir / "run.mcap"
    argv = [
        sys.executable,
        "-m",
        "swarmform.apps.cli",
        "launch",
        str(scenario),
        "--netem",
        str(netem),
        "--out",
        str(run_dir),
        "--quiet",
        "--seed",
        str(run.seed),
        "--record",
        str(recording),
    ]
    if run.duration_s is not None:
        argv += ["--duration", str(run.duration_s)]
    if not run.plots:
        argv.append("--no-plots")
    log_path = run_dir / "launch.log"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        try:
            code = process.wait(run.timeout_s)
        except subprocess.TimeoutExpired:
            process.terminate()
            try:
                process.wait(15.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            raise RuntimeError(f"launch exceeded {run.timeout_s:g} s (log: {log_path})") from None
    metrics_path = run_dir / "metrics.json"
    if code != 0 or not metrics_path.exists():
        tail = log_path.read_text(encoding="utf-8", errors="replace")[-4000:]
        raise RuntimeError(f"launch exited with {code}; log tail:\n{tail}")
    metrics: dict[str, Any] = json.loads(metrics_path.read_text(encoding="utf-8"))
    delivered = float(metrics.get("messages_delivered") or 0.0)
    dropped = float(metrics.get("messages_dropped") or 0.0)
    total = delivered + dropped
    metrics["delivered_fraction"] = delivered / total if total else None
    network_path = run_dir / "network.json"
    if network_path.exists():
        # Agent <-> agent links only: the operator link is kept clean (module doc).
        network = json.loads(network_path.read_text(encoding="utf-8"))
        ids = set(network.get("agents", {}))
        delivered = dropped = 0.0
        for info in network.get("agents", {}).values():
            for src, counters in info.get("links", {}).items():
                if src in ids:
                    delivered += float(counters.get("delivered", 0.0))
                    dropped += float(counters.get("dropped", 0.0))
                    dropped += float(counters.get("partitioned", 0.0))
                    dropped += float(counters.get("queue_dropped", 0.0))
        metrics["messages_delivered"] = delivered
        metrics["messages_dropped"] = dropped
        total = delivered + dropped
        metrics["delivered_fraction"] = delivered / total if total else None
    if recording.exists():
        from swarmform.recording.report import neighbour_age_from_recording

        metrics["mean_neighbour_age_s"] = neighbour_age_from_recording(recording)
    return metrics


@dataclass
class SweepOutcome:
    rows: list[dict[str, Any]] = field(default_factory=list)
    skipped: int = 0
    failed: int = 0
    ran: int = 0
    interrupted: bool = False
    """Ctrl-C stopped the sweep: `rows` are the runs that finished, `pending` the others."""
    pending: int = 0


def _load_done(out_root: Path, runs: Iterable[RunSpec]) -> dict[str, dict[str, Any]]:
    done: dict[str, dict[str, Any]] = {}
    for run in runs:
        path = run_dir_of(out_root, run) / "result.json"
        if path.exists():
            try:
                row = json.loads(path.read_text(encoding="utf-8"))
            except json.JSONDecodeError:
                continue
            if row.get("status") == "ok":
                done[run.run_id] = row
    return done


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the driver's to handle (it stops the workers itself), so
    a worker never dies half-way through reporting a result."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@dataclass
class _Pool:
    executor: cf.Executor
    close: Callable[[], None]
    """Wait for the work in flight, release everything."""
    abort: Callable[[], None]
    """Drop the work in flight at once (Ctrl-C)."""


def _process_pool(workers: int) -> cf.ProcessPoolExecutor:
    import multiprocessing

    return cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_ignore_sigint,
    )


def _make_executor(kind: ExecutorKind, workers: int, dask_scheduler: str | None) -> _Pool:
    """The executor and how to release what was created for it."""
    if kind == "thread":
        ex: cf.Executor = cf.ThreadPoolExecutor(max_workers=workers)
        # Threads cannot be stopped: an inproc run in flight finishes (seconds); a launch in
        # flight got the terminal's Ctrl-C itself.
        return _Pool(
            ex,
            lambda: ex.shutdown(wait=True),
            lambda: ex.shutdown(wait=False, cancel_futures=True),
        )
    if kind == "process":
        pex = _process_pool(workers)

        def kill() -> None:
            processes = list(getattr(pex, "_processes", {}).values())
            pex.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
            for process in processes:
                process.join(5.0)

        return _Pool(pex, lambda: pex.shutdown(wait=True, cancel_futures=True), kill)
    from distributed import Client, LocalCluster

    cluster = None
    if dask_scheduler:
        client = Client(dask_scheduler)  # type: ignore[no-untyped-call]
    else:
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        )
        client = Client(cluster)  # type: ignore[no-untyped-call]
    dex: cf.Executor = client.get_executor(pure=False)  # type: ignore[no-untyped-call]

    def close() -> None:
        client.close()  # type: ignore[no-untyped-call]
        if cluster is not None:
            cluster.close()  # type: ignore[no-untyped-call]

    return _Pool(dex, close, close)


STOP_POLL_S = 0.2
"""How often the sweep's driver looks at its `stop` event while it waits for runs."""


def run_sweep(
    runs: tuple[RunSpec, ...],
    out_root: Path,
    executor: ExecutorKind = "process",
    workers: int = 2,
    resume: bool = False,
    dask_scheduler: str | None = None,
    progress: bool = True,
    run_fn: RunFn = run_one,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    stop: threading.Event | None = None,
) -> SweepOutcome:
    """Run every RunSpec (skipping finished ones with `resume`); rows in `runs` order.

    A worker process that dies (segfault, `os._exit`, OOM kill) breaks a process pool and
    fails every run in flight; each of those is then rerun alone in a fresh one-process pool,
    so only the run that really crashes is recorded as `crashed`.

    `stop` set (the CLI sets it on Ctrl-C), or a KeyboardInterrupt in the driver, stops the
    workers and returns what finished, with `interrupted` set: every finished run already has
    its `result.json`, so `--resume` goes on from there. The event is the dependable way: a
    KeyboardInterrupt raised inside the futures' lock handling can leave a broken lock behind
    ("release unlocked lock", seen once in CI) instead of reaching this function.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    out_root.mkdir(parents=True, exist_ok=True)
    outcome = SweepOutcome()
    by_id: dict[str, dict[str, Any]] = _load_done(out_root, runs) if resume else {}
    outcome.skipped = len(by_id)
    todo = [r for r in runs if r.run_id not in by_id]
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("failed {task.fields[failed]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task("runs", total=len(runs), completed=outcome.skipped, failed=0)

        def finish(run: RunSpec, row: dict[str, Any]) -> None:
            by_id[run.run_id] = row
            (run_dir_of(out_root, run)).mkdir(parents=True, exist_ok=True)
            (run_dir_of(out_root, run) / "result.json").write_text(
                json.dumps(row, indent=2, sort_keys=True, default=str) + "\n", encoding="utf-8"
            )
            outcome.ran += 1
            if row.get("status") != "ok":
                outcome.failed += 1
            bar.update(task, advance=1, failed=outcome.failed)
            if on_row is not None:
                on_row(row)

        pool: _Pool | None = None
        try:
            pool = _make_executor(executor, workers, dask_scheduler)
            broken: list[RunSpec] = []
            futures = {pool.executor.submit(run_fn, run, str(out_root)): run for run in todo}
            waiting = set(futures)
            order = {future: k for k, future in enumerate(futures)}  # ties: in `runs` order
            while waiting:
                if stop is not None and stop.is_set():
                    raise KeyboardInterrupt  # the Ctrl-C the event stands for
                done, waiting = cf.wait(waiting, STOP_POLL_S, cf.FIRST_COMPLETED)
                for future in sorted(done, key=order.__getitem__):
                    run = futures[future]
                    try:
                        row = future.result()
                    except BrokenProcessPool:
                        broken.append(run)
                        continue
                    except Exception as exc:  # the executor itself failed (Dask worker lost)
                        row = _failed_row(run, f"{type(exc).__name__}: {exc}", out_root)
                    finish(run, row)
            pool.close()
            pool = None
            if broken:
                # Which run killed the pool is unknown: rerun each alone in its own process.
                with cf.ThreadPoolExecutor(max_workers=workers) as isolate:
                    rows = isolate.map(lambda r: _run_isolated(r, out_root, run_fn), broken)
                    for run, row in zip(broken, rows, strict=True):
                        finish(run, row)
        except KeyboardInterrupt:
            outcome.interrupted = True
            if pool is not None:
                pool.abort()
                pool = None
        finally:
            if pool is not None:
                pool.close()
    outcome.rows = [by_id[r.run_id] for r in runs if r.run_id in by_id]
    outcome.pending = len(runs) - len(outcome.rows)
    return outcome


def _run_isolated(run: RunSpec, out_root: Path, run_fn: RunFn) -> dict[str, Any]:
    with _process_pool(1) as pool:
        try:
            return pool.submit(run_fn, run, str(out_root)).result()
        except BrokenProcessPool:
            return _failed_row(run, "worker process crashed", out_root, "crashed")


def _failed_row(run: RunSpec, error: str, out_root: Path, status: str = "failed") -> dict[str, Any]:
    run_dir = run_dir_of(out_root, run)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "log.txt").write_text(error + "\n", encoding="utf-8")
    return {**run.params, "status": status, "error": error}


def cell_configs(runs: Iterable[RunSpec]) -> dict[str, SwarmformConfig]:
    """Each cell's config (the first seed's), for the per-cell figures."""
    from swarmform.config.loader import config_from_mapping

    configs: dict[str, SwarmformConfig] = {}
    for run in runs:
        cell = cell_id(run.params)
        if cell not in configs:
            configs[cell] = config_from_mapping(run.config_mapping, run.run_id)
    return configs


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)))
