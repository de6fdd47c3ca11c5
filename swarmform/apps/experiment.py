"""`swarmform experiment EXPERIMENT.toml --out DIR`: a network-degradation sweep.

Expands the experiment (link profiles × sizes × seeds), runs it in parallel with the chosen
`concurrent.futures` executor, shows a rich progress bar (runs done, failures, ETA), and
writes `DIR/results.csv`, `DIR/summary.md`, the loss × delay heat maps `DIR/*.png` and one
directory per run under `DIR/runs/`. A failed run is recorded with its traceback and the sweep
goes on; `--resume` skips runs whose `result.json` says ok. Ctrl-C stops the workers, writes
results.csv, summary.md and the figures of what finished, and says how to resume. Exit code 0
when every run succeeded, 1 when some failed, 2 on a bad experiment file, 130 on Ctrl-C.

Dask: `--executor dask` starts a local cluster of `--workers` processes; with
`--dask-scheduler tcp://HOST:8786` it submits to an existing `distributed` cluster instead
(run `dask scheduler` and `dask worker tcp://HOST:8786` on each machine, with swarmform
installed). Runs are self-contained (the scenario and profile travel with them); per-run files
are written by the worker, so give the workers a shared `--out` filesystem if you want them;
`results.csv` is always complete on the driver.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from swarmform.config import ConfigError

EXAMPLES = """examples:
  swarmform experiment configs/experiments/smoke.toml --out out/smoke --dry-run
  swarmform experiment configs/experiments/loss_delay_grid.toml --out out/grid --resume"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("experiment", type=Path, help="experiment TOML (configs/experiments/)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output dir, its files overwritten (default: out/<experiment name>)",
    )
    parser.add_argument(
        "--executor",
        choices=("process", "thread", "dask"),
        default="process",
        help="how runs go in parallel (dask: a local or --dask-scheduler cluster)",
    )
    parser.add_argument("--workers", type=int, default=None, help="parallel runs (default: cores)")
    parser.add_argument(
        "--dask-scheduler", default=None, help="tcp://HOST:8786 of a Dask scheduler (implies dask)"
    )
    parser.add_argument("--resume", action="store_true", help="skip runs already done")
    parser.add_argument(
        "--mode",
        choices=("inproc", "processes"),
        default=None,
        help="override the experiment's mode",
    )
    parser.add_argument("--limit", type=int, default=None, help="only the first N runs")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--dry-run", action="store_true", help="list the runs and exit")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from swarmform.experiment.results import write_sweep_outputs
    from swarmform.experiment.runner import cell_configs, default_workers, run_sweep
    from swarmform.experiment.spec import load_experiment

    try:
        experiment = load_experiment(args.experiment)
    except (ConfigError, ValueError) as error:
        print(f"swarmform experiment: {error}", file=sys.stderr)
        return 2
    runs = experiment.runs
    if args.mode is not None:
        runs = tuple(
            replace(r, mode=args.mode, params={**r.params, "mode": args.mode}) for r in runs
        )
    if args.limit is not None:
        runs = runs[: args.limit]
    out_dir: Path = args.out or Path("out") / experiment.spec.name
    if args.dry_run:
        for r in runs:
            print(f"{r.run_id}\t{r.params.get('netem')!r}")
        print(f"{len(runs)} runs")
        return 0
    workers = args.workers or default_workers()
    stop = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.SIG_IGN:  # a background job's ignored Ctrl-C stays ignored
        signal.signal(signal.SIGINT, lambda _signum, _frame: stop.set())
    try:
        outcome = run_sweep(
            runs,
            out_dir,
            executor="dask" if args.dask_scheduler else args.executor,
            workers=workers,
            resume=args.resume,
            dask_scheduler=args.dask_scheduler,
            progress=not args.quiet,
            stop=stop,
        )
    finally:
        if previous is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, previous)
    files = write_sweep_outputs(
        outcome.rows, out_dir, experiment.spec.name, cell_configs(runs), outcome.pending
    )
    print(
        f"{len(outcome.rows)} runs ({outcome.ran} ran, {outcome.skipped} resumed,"
        f" {outcome.failed} failed): {files.results_csv}, {files.summary_md.name},"
        f" {len(files.figures)} figures"
    )
    for row in outcome.rows:
        if row.get("status") != "ok":
            print(
                f"  {row['status']}: {row['run_id']}: {row.get('error', '')[:200]}"
                f" (log: {out_dir}/runs/{row['run_id']}/log.txt)",
                file=sys.stderr,
            )
    if outcome.interrupted:
        print(
            f"swarmform experiment: interrupted, {outcome.pending} runs not done; results so far"
            f" are in {out_dir}. Go on with: swarmform experiment {args.experiment}"
            f" --out {out_dir} --resume",
            file=sys.stderr,
        )
        return 130
    return 0 if outcome.failed == 0 and all(r.get("status") == "ok" for r in outcome.rows) else 1


if __name__ == "__main__":
    from swarmform.apps.cli import main

    raise SystemExit(main(["experiment", *sys.argv[1:]]))
