"""`swarmform compose --agents N --vehicle sim|simvehicle|sitl [--out FILE]`: a compose file.

Prints (or writes) a docker-compose project for N drones; see swarmform.deploy.compose for
the services, healthchecks, restart policies and the `netem` profile.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=int, default=4, help="number of drones")
    parser.add_argument("--vehicle", choices=("sim", "simvehicle", "sitl"), default="sim")
    parser.add_argument("--image", default="swarmform:latest", help="swarmform image tag")
    parser.add_argument("--netem", default=None, help="default spec of the netem profile")
    parser.add_argument("--out", type=Path, default=None, help="FILE (default: stdout)")


def run(args: argparse.Namespace) -> int:
    from swarmform.deploy.compose import DEFAULT_NETEM, compose_project, to_yaml

    try:
        netem = args.netem or DEFAULT_NETEM
        document = compose_project(args.agents, args.vehicle, args.image, netem)
    except ValueError as error:
        print(f"swarmform compose: {error}", file=sys.stderr)
        return 2
    text = to_yaml(document, args.vehicle, args.agents)
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    from swarmform.apps.cli import main

    raise SystemExit(main(["compose", *sys.argv[1:]]))
