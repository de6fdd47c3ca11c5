"""`swarmform demo`: the 4-drone corridor, one agent process per drone over Zenoh.

It is `swarmform launch configs/scenarios/corridor.toml` with the outputs in `--out`, then a
summary of the metrics and where the figures are.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT_SCENARIO = Path("configs/scenarios/corridor.toml")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--netem", default=None, help="optional link degradation for every agent")


def run(args: argparse.Namespace) -> int:
    from swarmform.apps import launcher

    # Parsed by the launcher's own parser, so the demo can never miss one of its options.
    launch_parser = argparse.ArgumentParser(prog="swarmform launch")
    launcher.add_arguments(launch_parser)
    launch_argv = [str(args.scenario), "--out", str(args.out)]
    if args.netem:
        launch_argv += ["--netem", args.netem]
    launch_args = launch_parser.parse_args(launch_argv)
    code = launcher.run(launch_args)
    metrics_path = args.out / "metrics.json"
    if metrics_path.exists():
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        keys = (
            "passed",
            "collisions",
            "min_pair_clearance_m",
            "min_ref_bound_margin_m",
            "final_consensus_error",
            "state_latency_p50_s",
            "missed_ticks",
        )
        print(json.dumps({k: metrics.get(k) for k in keys}, indent=2))
        figures = sorted(p.name for p in args.out.glob("*.png"))
        print(f"figures: {', '.join(str(args.out / f) for f in figures)}")
        print(f"metrics: {metrics_path}   trace: {args.out / 'trace.csv'}")
    return code
