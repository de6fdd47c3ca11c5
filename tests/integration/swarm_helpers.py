"""Helpers for multi-process tests: configs in tmp dirs, launching, finding leftover processes."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from swarmform.config.network import NetworkConfig
from swarmform.transport.bus import Bus
from swarmform.transport.messages import AgentState, Telemetry
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"


def swarm_config(
    tmp_path: Path, name: str, source: str = "corridor_fast.toml", **replace: str
) -> Path:
    """A copy of a test config with its own swarm name (so parallel tests never share keys)."""
    text = (DATA / source).read_text(encoding="utf-8")
    text = text.replace('name = "corridorfast"', f'name = "{name}"')
    for old, new in replace.items():
        assert old in text, f"{old!r} not in {source}"
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def swarmform(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarmform.apps.cli", *args]


def launch_argv(config: Path, out: Path, *extra: str) -> list[str]:
    """`swarmform launch` of `config` into `out`, quiet and without plots."""
    return swarmform("launch", str(config), "--out", str(out), "--quiet", "--no-plots", *extra)


def operator_argv(config: Path, script: Path, duration_s: float, *net: str) -> list[str]:
    """A headless `swarmform operator` playing `script`, for at most `duration_s`."""
    return swarmform(
        "operator",
        "--config",
        str(config),
        "--headless",
        "--script",
        str(script),
        "--duration",
        f"{duration_s:g}",
        *net,
    )


def launch(
    config: Path, out: Path, *extra: str, timeout_s: float = 150.0
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        launch_argv(config, out, *extra),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=ROOT,
    )


def metrics(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    return data


def processes_mentioning(marker: str) -> list[int]:
    """PIDs (other than ours) whose command line contains `marker`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmdline:
            found.append(int(entry.name))
    return found


def wait_for(
    predicate: Callable[[], bool], timeout_s: float = 10.0, interval_s: float = 0.05
) -> bool:
    """Poll `predicate` until it holds or `timeout_s` passed; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()


def port_open(port: int) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:`port`."""
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


class Processes:
    """Started subprocesses by name with their logs; everything left running is killed at
    the end (`kill_all`)."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        logs.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        self.procs[name] = subprocess.Popen(
            argv, stdout=(self.logs / f"{name}.log").open("wb"), stderr=subprocess.STDOUT, cwd=ROOT
        )
        return self.procs[name]

    def start_agents(self, config: Path, ids: Iterable[str], *extra: str) -> None:
        """`swarmform agent --config config --id …` for each id, named by its id."""
        for agent_id in ids:
            argv = swarmform("agent", "--config", str(config), "--id", agent_id, *extra)
            self.start(agent_id, argv)

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def stop(self, *names: str) -> None:
        """SIGTERM to each of `names`; each must then exit with 0 (else its log's tail)."""
        for name in names:
            self.procs[name].send_signal(signal.SIGTERM)
        for name in names:
            assert self.procs[name].wait(30) == 0, self.log(name)[-3000:]

    def kill_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@contextmanager
def router(tmp_path: Path, timeout_s: float = 30.0) -> Iterator[tuple[Processes, str, list[str]]]:
    """A plain `swarmform router` on a free port, up: the processes (router first), its
    endpoint and the network arguments of a client of it. Everything is killed on exit."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs = Processes(tmp_path / "logs")
    try:
        procs.start("router", swarmform("router", "--listen", endpoint))
        assert wait_for(lambda: port_open(port), timeout_s), procs.log("router")[-2000:]
        yield procs, endpoint, ["--mode", "client", "--connect", endpoint]
    finally:
        procs.kill_all()


def listener(swarm: str, endpoint: str) -> tuple[Bus, list[AgentState], dict[str, Telemetry]]:
    """A client bus of `endpoint` collecting every state and each agent's latest telemetry."""
    states: list[AgentState] = []
    telemetry: dict[str, Telemetry] = {}
    bus = Bus(NetworkConfig(mode="client", connect=[endpoint]), swarm=swarm, node_id="testprobe")
    bus.subscribe_states(states.append)
    bus.subscribe_telemetry(lambda t: telemetry.__setitem__(t.sender_id, t))
    return bus, states, telemetry
