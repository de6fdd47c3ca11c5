"""Start a whole swarm on this host as separate OS processes, watch it, stop it cleanly.

`launch` first checks every child's arguments (`deploy.preflight`: netem, vehicle URLs,
script, ports, paths; exit 2 with nothing started), then starts a Zenoh router (client mode,
the default; or a peer mesh, or an existing router), a monitor, optionally a recorder, one
agent per drone (with a MAVLink simvehicle each when asked) and the operator: a headless one
playing the scenario's steps (or `--script`), or, with `--interactive`, the console TUI in
this terminal. It shows a status table (`deploy.status`), reports a child that exits with an
error at once, with the error line from its log, forwards Ctrl-C/SIGTERM and never leaves
orphans: every child gets `PR_SET_PDEATHSIG`, so it is terminated even if the launcher itself
is killed. At the end it prints the run's summary and, when it did not pass, why.

The network is decided once (`LaunchNetwork`): each process's `NetworkConfig` is built here and
handed to the child as `--mode/--listen/--connect` (`network_argv`), and the launcher's own
status board opens its bus from the same `NetworkConfig` — nothing is parsed back.

Ports are picked free on 127.0.0.1 unless `router_port` is given, so parallel launches
(tests, several swarms) cannot collide.

Secure by default: every process runs with mTLS and the swarm's access control, with keys
made for the run in `<out>/keys/` (or the config's own `[security]`), unless `--insecure`;
`swarmform.deploy.credentials` decides it and counts what the router refused.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Literal

from swarmform.config.models import SwarmformConfig
from swarmform.config.network import NetworkConfig
from swarmform.deploy.credentials import LaunchSecurity, RefusalTally

if TYPE_CHECKING:
    import zenoh

    from swarmform.deploy.status import StatusBoard

PR_SET_PDEATHSIG = 1
ROUTER_START_TIMEOUT_S = 15.0
ROUTER_READY_LINE = b"swarmform router ready:"
ALIVE_TIMEOUT_S = 20.0
OPERATOR_MARGIN_S = 20.0
"""With an operator the run ends when its script does; this only catches one that hangs."""
EXIT_BAD_ARGUMENTS = 2
LOG_TAIL_BYTES = 8192


def _die_with_parent() -> None:
    """Runs in the child between fork and exec: SIGTERM when the launcher dies."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


LISTEN_PORTS_FROM = 20000
"""Lowest port `free_ports` hands out; it stays below the kernel's ephemeral range."""


def ephemeral_port_range() -> tuple[int, int]:
    """The ports the kernel gives outgoing connections (Linux's setting, else its default)."""
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[:2]
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def free_ports(count: int, kind: socket.SocketKind = socket.SOCK_STREAM) -> list[int]:
    """`count` distinct ports nobody listens on right now on 127.0.0.1 (TCP by default, or
    `SOCK_DGRAM`), drawn below the kernel's ephemeral range. Not a port the kernel hands out
    by binding to 0: that one is ephemeral, and any process's next outgoing connection may
    take it before our listener binds it (seen: a launched peer failing with "Address already
    in use" while other processes on the host were connecting)."""
    low, _ = ephemeral_port_range()
    if low - LISTEN_PORTS_FROM < 1000:  # an unusual range: the kernel's choice, as before
        return [_kernel_port(kind) for _ in range(count)]
    draw = random.SystemRandom()
    held: list[socket.socket] = []
    try:
        while len(held) < count:
            sock = socket.socket(socket.AF_INET, kind)
            try:
                sock.bind(("127.0.0.1", draw.randrange(LISTEN_PORTS_FROM, low)))
            except OSError:
                sock.close()
                continue
            held.append(sock)
        return [int(sock.getsockname()[1]) for sock in held]
    finally:
        for sock in held:
            sock.close()


def free_port(kind: socket.SocketKind = socket.SOCK_STREAM) -> int:
    """One of `free_ports`."""
    return free_ports(1, kind)[0]


def _kernel_port(kind: socket.SocketKind) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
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


def wait_for_ready(child: Child, line: bytes, timeout_s: float) -> bool:
    """Until `child` logged `line` (False if it exited or the time ran out). Why not a TCP
    connect: a TLS listener logs every connection that never handshakes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and child.process.poll() is None:
        if line in child.log_path.read_bytes():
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
    reported: bool = False
    """Its exit was already reported to the user."""


def error_line(log_path: Path) -> str | None:
    """The line of a child's log that says why it stopped: a `swarmform <cmd>: ...` line (the
    apps print their errors so), else the last line of a traceback, else the last line."""
    try:
        with log_path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - LOG_TAIL_BYTES))
            text = f.read().decode("utf-8", errors="replace")
    except OSError:
        return None
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if not lines:
        return None
    own = [line for line in lines if line.startswith("swarmform ")]
    if own:
        return own[-1]
    return lines[-1]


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

    def exits_to_report(self) -> list[tuple[Child, str]]:
        """Children that ended on their own with an error since the last call, each with the
        message to show (its exit code and the error line of its log)."""
        out = []
        for c in self.crashed():
            if not c.reported:
                c.reported = True
                c.log_file.flush()
                line = error_line(c.log_path)
                message = f"{c.name} exited with code {c.process.returncode}" + (
                    f": {line}" if line else ""
                )
                out.append((c, f"{message}  (log: {c.log_path})"))
        return out

    def crashed(self) -> list[Child]:
        """Children that ended on their own with a non-zero code."""
        return [
            c
            for c in self.children
            if c.process.poll() not in (None, 0) and not (c.stopping and c.process.returncode < 0)
        ]


def swarmform_argv(command: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "swarmform.apps.cli", command, *args]


def network_argv(net: NetworkConfig) -> list[str]:
    """`--mode/--listen/--connect` that make a child's `[network]` exactly `net`'s endpoints."""
    argv = ["--mode", net.mode]
    for endpoint in net.listen:
        argv += ["--listen", endpoint]
    for endpoint in net.connect:
        argv += ["--connect", endpoint]
    return argv


@dataclass(frozen=True)
class LaunchNetwork:
    """Every process's network: `observers` (monitor, recorder, operator, status board) and
    one per agent; `router_listen` is the endpoint of the router to start, if any."""

    observers: NetworkConfig
    agents: dict[str, NetworkConfig]
    router_listen: str | None = None

    @classmethod
    def peer_mesh(cls, base: NetworkConfig, agent_ids: tuple[str, ...]) -> LaunchNetwork:
        """Each agent listens on its own free port and dials every other; observers dial all."""
        ports = free_ports(len(agent_ids))
        own = {
            agent_id: f"tcp/127.0.0.1:{port}"
            for agent_id, port in zip(agent_ids, ports, strict=True)
        }
        everyone = list(own.values())
        agents = {
            agent_id: base.model_copy(
                update={
                    "mode": "peer",
                    "listen": [endpoint],
                    "connect": [e for e in everyone if e != endpoint],
                }
            )
            for agent_id, endpoint in own.items()
        }
        return cls(base.model_copy(update={"mode": "peer", "connect": everyone}), agents)

    @classmethod
    def via_router(
        cls, base: NetworkConfig, agent_ids: tuple[str, ...], endpoint: str, start: bool
    ) -> LaunchNetwork:
        """Everyone a client of the router at `endpoint` (started here when `start`)."""
        client = base.model_copy(update={"mode": "client", "connect": [endpoint]})
        return cls(client, dict.fromkeys(agent_ids, client), endpoint if start else None)


@dataclass(frozen=True)
class LaunchOptions:
    """What `swarmform launch` lets a user choose (see its `--help`)."""

    out_dir: Path = Path("out/launch")
    netem: str | None = None
    duration_s: float | None = None
    peer: bool = False
    router_port: int | None = None
    router: str | None = None
    operator: bool = True
    simvehicles: Literal["ardupilot", "px4"] | None = None
    autostart: bool = False
    plots: bool = True
    quiet: bool = False
    seed: int | None = None
    settle_s: float = 2.0
    record: Path | None = None
    script: Path | None = None
    interactive: bool = False
    insecure: bool = False
    allow_replay: bool = False
    foxglove: bool = False
    foxglove_port: int = 8765

    def network(self, config: SwarmformConfig) -> LaunchNetwork:
        ids = config.swarm.agent_ids
        if self.peer:
            return LaunchNetwork.peer_mesh(config.network, ids)
        if self.router is not None:
            return LaunchNetwork.via_router(config.network, ids, self.router, start=False)
        endpoint = f"tcp/127.0.0.1:{self.router_port or free_port()}"
        return LaunchNetwork.via_router(config.network, ids, endpoint, start=True)


def _simvehicle_argv(
    config: SwarmformConfig, agent_id: str, autopilot: str, port: int
) -> list[str]:
    index = config.swarm.agent_ids.index(agent_id)
    cov = config.swarm.agent(agent_id).covariance.matrix()
    sigma_m = math.sqrt(max(cov[0][0], cov[1][1]))
    return swarmform_argv(
        "simvehicle",
        "--autopilot",
        autopilot,
        "--listen",
        f"udpin:127.0.0.1:{port}",
        "--sysid",
        str(index + 1),
        "--seed",
        str(index),
        # The simulated estimator reports the accuracy the config describes.
        "--gps-h-acc-m",
        repr(sigma_m),
        "--odometry-sigma-m",
        repr(sigma_m),
    )


def _start_agents(
    group: ProcessGroup,
    config: SwarmformConfig,
    config_path: str,
    options: LaunchOptions,
    network: LaunchNetwork,
    netem_t0_s: float,
    secure: LaunchSecurity,
) -> None:
    for agent_id in config.swarm.agent_ids:
        extra = ["--autostart"] if options.autostart else []
        if options.simvehicles is not None:
            udp_port = free_port(socket.SOCK_DGRAM)
            argv = _simvehicle_argv(config, agent_id, options.simvehicles, udp_port)
            group.start(f"{agent_id}-vehicle", argv)
            extra += ["--vehicle", f"udpout:127.0.0.1:{udp_port}"]
        if options.netem:
            extra += ["--netem", options.netem, "--netem-t0", repr(netem_t0_s)]
        if options.seed is not None:
            extra += ["--seed", str(options.seed)]
        net = [*network_argv(network.agents[agent_id]), *secure.argv()]
        argv = swarmform_argv("agent", "--config", config_path, "--id", agent_id, *net, *extra)
        group.start(agent_id, argv, env=secure.env() if options.peer else None)


def launch(
    config: SwarmformConfig, config_path: Path, options: LaunchOptions, stop: threading.Event
) -> int:
    """Run the swarm of `config` (loaded from `config_path`) to its end or until `stop` is
    set (the app sets it on SIGINT/SIGTERM); the exit code (2: bad arguments, nothing ran)."""
    from swarmform.deploy.credentials import launch_security
    from swarmform.deploy.preflight import check, ensure_paths
    from swarmform.deploy.status import StatusBoard
    from swarmform.security import Identity, Role

    terminal = sys.stdin.isatty() and sys.stdout.isatty()
    found = check(config, options, terminal)
    problems = found.errors or ensure_paths(options)
    if problems:
        for problem in problems:
            print(f"swarmform launch: {problem}", file=sys.stderr)
        return EXIT_BAD_ARGUMENTS
    for warning in found.warnings:
        print(f"swarmform launch: warning: {warning}", file=sys.stderr)
    out_dir = options.out_dir
    group = ProcessGroup(out_dir / "logs")
    path = str(config_path)
    scenario_s = config.scenario.duration_s if config.scenario is not None else None
    duration_s = options.duration_s if options.duration_s is not None else scenario_s
    if options.interactive:
        duration_s = options.duration_s  # until the operator quits, unless told otherwise
    try:
        network = options.network(config)
        secure = launch_security(
            config,
            config_path,
            out_dir,
            insecure=options.insecure,
            allow_replay=options.allow_replay,
            external_router=options.router is not None,
            record=options.record is not None,
        )
        status_net = secure.session(config, network.observers, Identity(Role.LAUNCHER))
    except ValueError as error:  # security settings that cannot work, named
        print(f"swarmform launch: {error}", file=sys.stderr)
        return EXIT_BAD_ARGUMENTS
    print(secure.describe(), file=sys.stderr, flush=True)
    deciders = ["router"] if network.router_listen is not None else []
    if options.peer:
        deciders = ["monitor", "recorder", "operator", *config.swarm.agent_ids]
    refusals = RefusalTally([group.log_dir / f"{name}.log" for name in deciders])
    code = 0
    board: StatusBoard | None = None

    def note(line: str) -> None:
        if board is not None:
            board.note(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def report_exits() -> bool:
        exits = group.exits_to_report()
        for _child, message in exits:
            note(f"swarmform launch: {message}")
        return bool(exits)

    try:
        if network.router_listen is not None:
            argv = ["--listen", network.router_listen, *secure.router_argv(path)]
            router = group.start("router", swarmform_argv("router", *argv), env=secure.env())
            if not wait_for_ready(router, ROUTER_READY_LINE, ROUTER_START_TIMEOUT_S):
                report_exits()
                print("swarmform launch: the router did not come up", file=sys.stderr)
                return 1
        observer_net = [*network_argv(network.observers), *secure.argv()]
        observer_env = secure.env() if options.peer else None
        monitor_args = ["--config", path, "--out", str(out_dir), *observer_net]
        if not options.plots:
            monitor_args.append("--no-plots")
        if options.foxglove:
            monitor_args += ["--foxglove", "--foxglove-port", str(options.foxglove_port)]
            note(f"swarmform launch: Foxglove: ws://127.0.0.1:{options.foxglove_port}")
        netem_t0_s = time.monotonic()
        monitor = group.start("monitor", swarmform_argv("monitor", *monitor_args), observer_env)
        recorder: Child | None = None
        if options.record is not None:
            record_args = ["--config", path, "--out", str(options.record), *observer_net]
            recorder = group.start("recorder", swarmform_argv("record", *record_args), observer_env)
        _start_agents(group, config, path, options, network, netem_t0_s, secure)
        board = StatusBoard(config, status_net, quiet=options.quiet)
        board.start()
        alive = board.wait_all_alive(ALIVE_TIMEOUT_S, stop, abort=report_exits)
        if not alive and not group.crashed() and not stop.is_set():
            missing = sorted(set(config.swarm.agent_ids) - set(board.status.live_agents()))
            note(
                f"swarmform launch: not alive within {ALIVE_TIMEOUT_S:g} s: "
                f"{', '.join(missing)} (logs in {group.log_dir}/)"
            )
        if not options.operator:
            endpoint = ",".join(network.observers.connect) or "its router"
            credentials = " " + " ".join(secure.argv())
            note(
                f"swarmform launch: no operator started; fly it with: swarmform operator "
                f"--config {path} --connect {endpoint}{credentials}"
                + ("" if duration_s is None else f"  (the launch ends after {duration_s:g} s)")
            )
        operator: Child | None = None
        start_s = time.monotonic()
        if options.interactive and not group.crashed() and not stop.is_set():
            operator_net = secure.session(config, network.observers, Identity(Role.OPERATOR))
            _run_interactive(
                config, network.observers, operator_net, duration_s, group, board, out_dir
            )
        elif options.operator and (found.script_commands or options.script is not None):
            # The headless operator plays the config's [[scenario.step]] list (or --script).
            operator_args = ["--config", path, "--headless"]
            if options.script is not None:
                operator_args += ["--script", str(options.script)]
            if duration_s is not None:
                operator_args += ["--duration", str(duration_s)]
            argv = swarmform_argv("operator", *operator_args, *observer_net)
            operator = group.start("operator", argv, observer_env)
        while not stop.is_set() and not options.interactive:
            if report_exits() or group.crashed():
                break
            if operator is not None and operator.process.poll() is not None:
                break
            margin_s = OPERATOR_MARGIN_S if operator is not None else 0.0
            elapsed_s = time.monotonic() - start_s
            if duration_s is not None and elapsed_s >= duration_s + margin_s:
                break
            board.render(elapsed_s, duration_s)
            _note_refusals(refusals, note)
            stop.wait(0.1)
        if operator is not None and operator.process.poll() is not None and not stop.is_set():
            stop.wait(options.settle_s)  # let the swarm settle after the last command
        board.render(time.monotonic() - start_s, duration_s, final=True)
        board.finish()
        if recorder is not None:
            # Stop recording together with the monitor, so both cover the same window.
            recorder.process.send_signal(signal.SIGTERM)
        group.stop(monitor, timeout_s=60.0)
        if recorder is not None:
            group.stop(recorder, timeout_s=30.0)
    finally:
        report_exits()
        crashed = group.crashed()
        group.stop_all()
        if board is not None:
            board.close()
        if crashed:
            code = 1
    print(refusals.report(secure, out_dir), file=sys.stderr)
    takeoff = "takeoff" in found.script_commands or options.interactive
    failed = [c.name for c in crashed]
    return _report(out_dir, group.log_dir, config, board, takeoff, failed) or code


def _note_refusals(refusals: RefusalTally, note: Callable[[str], None]) -> None:
    """Say, as it happens, that the access control refused someone."""
    before = (refusals.counter.dropped, refusals.counter.refused_links)
    now = refusals.poll()
    if now != before:
        note(f"swarmform launch: refused so far: {now[0]} message(s), {now[1]} connection(s)")


def _run_interactive(
    config: SwarmformConfig,
    network: NetworkConfig,
    operator_net: NetworkConfig | zenoh.Config,
    duration_s: float | None,
    group: ProcessGroup,
    board: StatusBoard,
    out_dir: Path,
) -> None:
    """The console TUI in this terminal, on the launch's observer network as the operator
    identity (`operator_net`), until the operator quits (or `duration_s`); children that exit
    meanwhile are shown among its warnings."""
    from swarmform.console.app import prepare_input, run_console, settings_from_config

    settings = settings_from_config(config, network)
    console = prepare_input(settings, "keyboard", None, None, False, duration_s)

    lines: dict[str, str] = {}  # one read of each log, not one per console tick

    def child_warnings() -> list[str]:
        for c in group.crashed():
            if c.name not in lines:
                lines[c.name] = f"{c.name} exited with code {c.process.returncode}: " + (
                    error_line(c.log_path) or f"see {c.log_path}"
                )
        return list(lines.values())

    board.muted = True
    try:
        run_console(
            settings,
            console,
            headless=False,
            external_warnings=child_warnings,
            title=f"swarmform launch — {config.swarm.name} (outputs in {out_dir}/)",
            bus_network=operator_net,
        )
    finally:
        board.muted = False


def _report(
    out_dir: Path,
    log_dir: Path,
    config: SwarmformConfig,
    board: StatusBoard | None,
    takeoff_commanded: bool,
    crashed: list[str],
) -> int:
    """Print the run's summary, why it did not pass (`crashed`: children that exited with an
    error, reported above), and the files it wrote; 1 when the monitor wrote nothing."""
    from swarmform.deploy.status import failure_detail
    from swarmform.io.metrics import summary

    metrics_path = out_dir / "metrics.json"
    if not metrics_path.exists():
        print(
            f"swarmform launch: the monitor wrote no metrics (logs in {log_dir}/)",
            file=sys.stderr,
        )
        return 1
    metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
    print(json.dumps(summary(metrics), indent=2))
    passed = metrics.get("passed")
    verdict = {True: "PASSED", False: "NOT PASSED", None: "no verdict"}.get(passed, "?")
    line = f"result: {verdict} ({metrics.get('passed_reason', '?')})"
    if crashed:
        line += f": {', '.join(crashed)} exited with an error (see above)"
    elif board is not None:
        goal = config.scenario.goal if config.scenario is not None else None
        detail = failure_detail(metrics, goal, board.flight, takeoff_commanded)
        if detail is not None:
            line += f": {detail}"
    print(line)
    written = sorted(p.name for p in out_dir.iterdir() if p.is_file())
    print(f"outputs in {out_dir}/: {', '.join(written)}; logs in {log_dir}/")
    return 0
