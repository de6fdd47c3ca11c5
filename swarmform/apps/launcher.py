"""`swarmform launch CONFIG.toml [--netem PROFILE] [--duration S] [--out DIR]`.

Starts, as separate OS processes: a Zenoh router (when the config's network mode is
`client`, the default for launches; `--peer` builds a peer mesh instead), a monitor, one
agent per drone and, for a scenario, a headless operator playing the scenario's script.
It prints a live status table from the agents' telemetry, forwards Ctrl-C/SIGTERM,
returns non-zero if any child crashed, and never leaves orphans: every child gets
`PR_SET_PDEATHSIG`, so it is terminated even if the launcher itself is killed.

Ports are picked free on 127.0.0.1 unless `--router-port` is given, so parallel launches
(tests, several swarms) cannot collide.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from swarmform.apps.common import stop_on_signals
from swarmform.config import SwarmformConfig, load_config

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Runs in the child between fork and exec: SIGTERM when the launcher dies."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def wait_for_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.settimeout(0.2)
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


@dataclass
class Child:
    name: str
    process: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes]
    stopping: bool = False


class ProcessGroup:
    """The children of one launch; stops them in reverse start order."""

    def __init__(self, log_dir: Path) -> None:
        self.children: list[Child] = []
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Child:
        log_path = self.log_dir / f"{name}.log"
        log_file = log_path.open("wb")
        process = subprocess.Popen(
            argv,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent,
            env={**os.environ, **(env or {})},
        )
        child = Child(name, process, log_path, log_file)
        self.children.append(child)
        return child

    def stop(self, child: Child, timeout_s: float = 10.0) -> int:
        child.stopping = True
        if child.process.poll() is None:
            child.process.send_signal(signal.SIGTERM)
            try:
                child.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()
        child.log_file.close()
        return child.process.returncode

    def stop_all(self) -> None:
        for child in reversed(self.children):
            self.stop(child)

    def crashed(self) -> list[Child]:
        """Children that ended on their own with a non-zero code."""
        return [
            c
            for c in self.children
            if c.process.poll() not in (None, 0) and not (c.stopping and c.process.returncode < 0)
        ]


def swarmform_argv(command: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "swarmform.apps.cli", command, *args]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="swarm or scenario TOML")
    parser.add_argument("--netem", default=None, help="netem spec or profile TOML for every agent")
    parser.add_argument(
        "--duration", type=float, default=None, help="seconds (default: scenario's)"
    )
    parser.add_argument("--out", type=Path, default=Path("out/launch"))
    parser.add_argument("--peer", action="store_true", help="peer mesh instead of a router")
    parser.add_argument(
        "--router-port", type=int, default=None, help="port for the router it starts"
    )
    parser.add_argument(
        "--router",
        default=None,
        metavar="ENDPOINT",
        help="use this running router (no router started)",
    )
    parser.add_argument(
        "--no-operator", action="store_true", help="do not start the scripted operator"
    )
    parser.add_argument(
        "--simvehicles",
        choices=["ardupilot", "px4"],
        default=None,
        help="start one MAVLink simvehicle per drone and fly it over MAVLink (UDP, loopback)",
    )
    parser.add_argument("--autostart", action="store_true", help="agents fly without activate")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no live status table")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument(
        "--settle",
        type=float,
        default=2.0,
        help="seconds to keep recording after the operator's script ended",
    )
    parser.add_argument(
        "--record", type=Path, default=None, help="also record the run to FILE.mcap"
    )


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    group = ProcessGroup(out_dir / "logs")
    stop = stop_on_signals()
    config_path = str(args.config)
    scenario_s = config.scenario.duration_s if config.scenario is not None else None
    duration_s = args.duration if args.duration is not None else scenario_s
    code = 0
    try:
        net_args: list[str] = []
        agent_net: dict[str, list[str]] = {}
        if args.peer:
            ports = {agent_id: free_tcp_port() for agent_id in config.swarm.agent_ids}
            endpoints = [f"tcp/127.0.0.1:{p}" for p in ports.values()]
            for agent_id, port in ports.items():
                own = f"tcp/127.0.0.1:{port}"
                agent_net[agent_id] = ["--mode", "peer", "--listen", own] + [
                    x for e in endpoints if e != own for x in ("--connect", e)
                ]
            net_args = ["--mode", "peer"] + [x for e in endpoints for x in ("--connect", e)]
        elif args.router is not None:
            net_args = ["--mode", "client", "--connect", args.router]
            agent_net = {agent_id: net_args for agent_id in config.swarm.agent_ids}
        else:
            port = args.router_port or free_tcp_port()
            endpoint = f"tcp/127.0.0.1:{port}"
            group.start("router", swarmform_argv("router", "--listen", endpoint))
            if not wait_for_port(port, 15.0):
                print("swarmform launch: the router did not come up", file=sys.stderr)
                return 1
            net_args = ["--mode", "client", "--connect", endpoint]
            agent_net = {agent_id: net_args for agent_id in config.swarm.agent_ids}
        monitor_args = ["--config", config_path, "--out", str(out_dir), *net_args]
        if args.no_plots:
            monitor_args.append("--no-plots")
        netem_t0_s = time.monotonic()
        monitor = group.start("monitor", swarmform_argv("monitor", *monitor_args))
        recorder: Child | None = None
        if args.record is not None:
            record_args = ["--config", config_path, "--out", str(args.record), *net_args]
            recorder = group.start("recorder", swarmform_argv("record", *record_args))
        for k, agent_id in enumerate(config.swarm.agent_ids):
            extra = ["--autostart"] if args.autostart else []
            if args.simvehicles is not None:
                udp_port = free_udp_port()
                cov = config.swarm.agent(agent_id).covariance.matrix()
                sigma_m = math.sqrt(max(cov[0][0], cov[1][1]))
                group.start(
                    f"{agent_id}-vehicle",
                    swarmform_argv(
                        "simvehicle",
                        "--autopilot",
                        args.simvehicles,
                        "--listen",
                        f"udpin:127.0.0.1:{udp_port}",
                        "--sysid",
                        str(k + 1),
                        "--seed",
                        str(k),
                        # The simulated estimator reports the accuracy the config describes.
                        "--gps-h-acc-m",
                        repr(sigma_m),
                        "--odometry-sigma-m",
                        repr(sigma_m),
                    ),
                )
                extra += ["--vehicle", f"udpout:127.0.0.1:{udp_port}"]
            if args.netem:
                extra += ["--netem", args.netem, "--netem-t0", repr(netem_t0_s)]
            if args.seed is not None:
                extra += ["--seed", str(args.seed)]
            group.start(
                agent_id,
                swarmform_argv(
                    "agent", "--config", config_path, "--id", agent_id, *agent_net[agent_id], *extra
                ),
            )
        status = StatusBoard(config, net_args, quiet=args.quiet)
        status.start()
        if not status.wait_all_alive(20.0, stop):
            print("swarmform launch: not every agent came alive within 20 s", file=sys.stderr)
        operator: Child | None = None
        has_script = config.scenario is not None and bool(config.scenario.step)
        if has_script and not args.no_operator:
            # The headless operator plays the config's [[scenario.step]] list itself.
            operator_args = ["--config", config_path, "--headless"]
            if duration_s is not None:
                operator_args += ["--duration", str(duration_s)]
            operator = group.start(
                "operator", swarmform_argv("operator", *operator_args, *net_args)
            )
        start_s = time.monotonic()
        while not stop.is_set():
            if group.crashed():
                break
            if operator is not None and operator.process.poll() is not None:
                break
            # With an operator the run ends when its script does (it keeps its own time);
            # the margin only catches an operator that hangs.
            margin_s = 20.0 if operator is not None else 0.0
            if duration_s is not None and time.monotonic() - start_s >= duration_s + margin_s:
                break
            status.render()
            stop.wait(0.5)
        if operator is not None and operator.process.poll() is not None and not stop.is_set():
            stop.wait(args.settle)  # let the swarm settle after the last command
        status.close()
        if recorder is not None:
            # Stop recording together with the monitor, so both cover the same window.
            recorder.process.send_signal(signal.SIGTERM)
        group.stop(monitor, timeout_s=60.0)
        if recorder is not None:
            group.stop(recorder, timeout_s=30.0)
    finally:
        crashed = group.crashed()
        group.stop_all()
        for child in crashed:
            print(
                f"swarmform launch: {child.name} exited with {child.process.returncode}"
                f" (log: {child.log_path})",
                file=sys.stderr,
            )
        if crashed:
            code = 1
    if (out_dir / "metrics.json").exists():
        print(
            f"outputs in {out_dir}/: metrics.json, trace.csv, network.json, *.png;"
            f" logs in {group.log_dir}/"
        )
    else:
        print(
            f"swarmform launch: the monitor wrote no metrics (logs in {group.log_dir}/)",
            file=sys.stderr,
        )
        code = code or 1
    return code


class StatusBoard:
    """The launcher's own Zenoh view: liveliness and telemetry, as a table on stderr."""

    def __init__(self, config: SwarmformConfig, net_args: list[str], quiet: bool) -> None:
        from swarmform.apps.common import network_overrides
        from swarmform.transport.bus import Bus
        from swarmform.transport.messages import Telemetry

        mode = net_args[net_args.index("--mode") + 1]
        connect = [net_args[k + 1] for k, a in enumerate(net_args) if a == "--connect"]
        net = network_overrides(config.network, mode, connect, None)
        self.ids = config.swarm.agent_ids
        self.quiet = quiet
        self.alive: dict[str, bool] = {}
        self.telemetry: dict[str, Telemetry] = {}
        self._lock = threading.Lock()
        self._bus = Bus(net, swarm=config.swarm.name, node_id="launcher")
        self._last_render_s = 0.0

    def start(self) -> None:
        from swarmform.transport.messages import Telemetry

        def on_alive(agent_id: str, alive: bool) -> None:
            with self._lock:
                self.alive[agent_id] = alive

        def on_telemetry(msg: Telemetry) -> None:
            with self._lock:
                self.telemetry[msg.sender_id] = msg

        self._bus.subscribe_liveliness(on_alive)
        self._bus.subscribe_telemetry(on_telemetry)

    def wait_all_alive(self, timeout_s: float, stop: threading.Event) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not stop.is_set():
            with self._lock:
                if all(self.alive.get(i) for i in self.ids):
                    return True
            stop.wait(0.05)
        return False

    def render(self) -> None:
        now_s = time.monotonic()
        if self.quiet or now_s - self._last_render_s < 2.0:
            return
        self._last_render_s = now_s
        with self._lock:
            rows = []
            for agent_id in self.ids:
                t = self.telemetry.get(agent_id)
                alive = "up" if self.alive.get(agent_id) else "DOWN"
                if t is None:
                    rows.append(f"  {agent_id:<8} {alive:<5} (no telemetry yet)")
                    continue
                margin = "-" if t.min_margin_m is None else f"{t.min_margin_m:+.2f}"
                rows.append(
                    f"  {agent_id:<8} {alive:<5} {t.mode:<14} ticks {t.tick:>6}"
                    f" missed {t.missed_ticks:>4}  margin {margin:>6} m"
                    f"{'  ACTIVE' if t.constraint_active else ''}"
                )
        print("\n".join(["swarm status:", *rows]), file=sys.stderr, flush=True)

    def close(self) -> None:
        self._bus.close()


if __name__ == "__main__":
    from swarmform.apps.cli import main

    raise SystemExit(main(["launch", *sys.argv[1:]]))
