"""`swarmform replay FILE.mcap [--speed X] --connect ENDPOINT`: republish a recording.

Keeps the original keys and sender ids (see swarmform.recording.replay). `--config` supplies
the network settings (mode, endpoints); without it, `--mode`/`--connect` alone are used.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

from swarmform.config import ConfigError, load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="FILE.mcap")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--config", type=Path, default=None, help="config with [network]")
    parser.add_argument("--mode", choices=["peer", "client"], default=None)
    parser.add_argument("--connect", action="append", default=None)
    parser.add_argument("--listen", action="append", default=None)


def run(args: argparse.Namespace) -> int:
    from swarmform.apps.agent import network_overrides
    from swarmform.config.network import NetworkConfig
    from swarmform.recording.replay import replay
    from swarmform.runtime.clock import WallClock

    if not args.recording.exists():
        print(f"swarmform replay: {args.recording}: no such file", file=sys.stderr)
        return 2
    try:
        base = load_config(args.config).network if args.config else NetworkConfig()
    except ConfigError as error:
        print(f"swarmform replay: {error}", file=sys.stderr)
        return 2
    net = network_overrides(base, args.mode, args.connect, args.listen)
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        stats = replay(args.recording, net, WallClock(), args.speed, stop, args.listen)
    except ValueError as error:
        print(f"swarmform replay: {error}", file=sys.stderr)
        return 2
    print(f"replayed {stats.published} messages ({stats.by_kind}), skipped {stats.skipped}")
    return 0


if __name__ == "__main__":
    from swarmform.apps.cli import main

    raise SystemExit(main(["replay", *sys.argv[1:]]))
