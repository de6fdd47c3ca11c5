"""Plumbing the process benchmarks share (runtime, scale, flood, security): free ports, the
swarm config they fly, /proc usage, starting a plain router, stopping children, and the
probe that keeps every agent's latest telemetry.

Imported as `common` (each benchmark puts bench/ and the checkout on sys.path)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarmform.deploy.launch import free_port  # noqa: E402
from swarmform.transport.messages import Telemetry  # noqa: E402

__all__ = [
    "ROOT",
    "LatestTelemetry",
    "agent_argv",
    "client_conf",
    "free_port",
    "proc_cpu_s",
    "proc_usage",
    "start_plain_router",
    "stop_processes",
    "swarm_toml",
    "wait_port",
]

CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
CLI = [sys.executable, "-m", "swarmform.apps.cli"]
SCOUTING_OFF: dict[str, Any] = {"scouting": {"multicast": {"enabled": False}}}


def wait_port(port: int, timeout_s: float = 15.0) -> None:
    """Until something listens on 127.0.0.1:`port`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port}")


def swarm_toml(name: str, n: int, rate_hz: float, state_rate_hz: float | None = None) -> str:
    """N agents a0 … a{N-1} on a grid at `rate_hz` (and `state_rate_hz` when given), with the
    normalised consensus and 1 Hz telemetry every process benchmark flies."""
    agents = "\n".join(f'[[swarm.agents]]\nid = "a{i}"\n' for i in range(n))
    state = "" if state_rate_hz is None else f"state_rate_hz = {state_rate_hz}"
    return textwrap.dedent(
        f"""
        [swarm]
        name = "{name}"
        shape = "grid"
        initial_eta = [0.0, 5.0, 5.0, 0.0, 0.0]
        {agents}
        [controller]
        rate_hz = {rate_hz}
        {state}
        consensus_gain = 4.0
        normalise_consensus = true
        clearance_m = 1.0
        [runtime]
        telemetry_rate_hz = 1.0
        """
    )


def agent_argv(config: Path, agent_id: str, *extra: str) -> list[str]:
    """`swarmform agent` flying `config` as `agent_id` at once (`--autostart`), logging only
    warnings, with `extra` (network, security) arguments."""
    argv = ["--config", str(config), "--id", agent_id, "--autostart", "--log-level", "WARNING"]
    return [*CLI, "agent", *argv, *extra]


def proc_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of a live process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_usage(pid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MiB) of a live process from /proc."""
    rss_mib = int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 2**20
    return proc_cpu_s(pid), rss_mib


def client_conf(endpoint: str) -> dict[str, Any]:
    """A raw zenoh-python client config for `endpoint`, multicast scouting off."""
    return {"mode": "client", "connect": {"endpoints": [endpoint]}, **SCOUTING_OFF}


def start_plain_router(
    *extra: str, env: Mapping[str, str] | None = None, cwd: Path | None = None
) -> tuple[subprocess.Popen[bytes], str]:
    """A `swarmform router` on a free port (plus `extra` arguments), once it listens; with
    its endpoint."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        [*CLI, "router", "--listen", endpoint, *extra],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        cwd=cwd,
    )
    try:
        wait_port(port)
    except RuntimeError:
        stop_processes([router])
        raise
    return router, endpoint


def stop_processes(procs: list[subprocess.Popen[bytes]], timeout_s: float = 15.0) -> None:
    """SIGTERM to each child still running, last started first; kill what outlives
    `timeout_s`."""
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class LatestTelemetry:
    """Every agent's latest telemetry, as a bus's telemetry callback receives it."""

    def __init__(self) -> None:
        self.latest: dict[str, Telemetry] = {}
        self.lock = threading.Lock()

    def __call__(self, msg: Telemetry) -> None:
        with self.lock:
            self.latest[msg.sender_id] = msg

    def snapshot(self) -> dict[str, Telemetry]:
        with self.lock:
            return dict(self.latest)

    def wait_for(self, n: int, timeout_s: float, poll_s: float = 0.1) -> int:
        """Until `n` agents reported (or `timeout_s` passed); how many did."""
        deadline = time.monotonic() + timeout_s
        while len(self.snapshot()) < n and time.monotonic() < deadline:
            time.sleep(poll_s)
        return len(self.snapshot())

    def counters(self) -> dict[str, tuple[int, int]]:
        """(tick, missed_ticks) of each agent now, to difference over a window."""
        return {k: (v.tick, v.missed_ticks) for k, v in self.snapshot().items()}
