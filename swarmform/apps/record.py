"""`swarmform record --config CONFIG --out FILE.mcap [--duration S]`: record a swarm.

Subscribes to the swarm's whole key space (`Bus.subscribe_all`: undecoded, no link
emulation — exactly what was sent) and writes every valid sample to MCAP, one channel per key,
JSON with JSON Schema (see swarmform.recording). Stops on SIGINT/SIGTERM or after
`--duration`, finishes the file (summary and index) and exits 0.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from swarmform.apps.common import add_network_arguments, network_from_args, stop_on_signals
from swarmform.config import load_config

LOG = logging.getLogger("swarmform.record")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, required=True, help="swarm or scenario TOML")
    parser.add_argument("--out", type=Path, required=True, help="FILE.mcap")
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    add_network_arguments(parser)
    parser.add_argument("--log-level", default="INFO")


def run(args: argparse.Namespace) -> int:
    from swarmform.recording.mcap_io import Recorder
    from swarmform.transport.bus import Bus

    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s record %(levelname)s %(message)s",
    )
    config = load_config(args.config)
    net = network_from_args(config.network, args)
    stop = stop_on_signals()
    # The edge of the system: the recorder stamps log times with the host's clocks.
    recorder = Recorder(
        args.out,
        now_ns=time.time_ns,
        monotonic_minus_unix_s=time.monotonic() - time.time(),
        info={"swarm": config.swarm.name, "config": str(args.config)},
    )
    try:
        with Bus(net, swarm=config.swarm.name, node_id="recorder") as bus:
            bus.subscribe_all(recorder.on_sample)
            LOG.info("recording swarm %s to %s", config.swarm.name, args.out)
            stop.wait(args.duration)
    finally:
        recorder.close()
    LOG.info(
        "wrote %s: %d messages, rejected %s",
        args.out,
        recorder.messages,
        recorder.rejections.snapshot(),
    )
    return 0


if __name__ == "__main__":
    from swarmform.apps.cli import main

    raise SystemExit(main(["record", *sys.argv[1:]]))
