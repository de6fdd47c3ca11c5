"""Scale benchmark: N agent processes through one router against raw zenoh-python, same run.

For each rate (control `--rates`, default 20 and 10 Hz) and each N in `--sizes` (default
8,16,32; 64 on request) it runs two cases back to back on the same machine, through one
router, and for each N in `--peer-sizes` (default 8,16) the same two cases as a peer mesh (every
process listens on its own port and dials the others; no router):

* **agents**: N `swarmform agent --autostart --insecure` processes on `sim://` vehicles, each
  a client of one `swarmform router` on a free 127.0.0.1 port, started with the launcher's own
  `deploy.launch` pieces (`ProcessGroup`, `LaunchNetwork.via_router`, `network_argv`,
  `swarmform_argv`, the router's ready line). After every agent reports, a window of
  `--duration` seconds is measured: missed ticks % (from each agent's telemetry counters,
  differenced over the window), state latency p50/p99 (each agent's own send → receive
  callback figure, telemetry `links["state_latency"]`, host monotonic clock), CPU % of a core
  and RSS per agent (median over the agents) and the router's CPU %.
* **raw**: N plain zenoh-python processes in the agents' pattern (each publishes its own key
  at the state rate with an encoded `AgentState`'s size and subscribes to all) through the
  same kind of router: the same columns, no swarmform code. The ratios agents/raw of latency
  p50 and CPU per process are printed: what the project costs over the transport itself.

CPU and RSS come from psutil (a dependency of the project). `--state-rate` sets
`controller.state_rate_hz` of the agents' config (default: every tick up to 10 Hz, as the
agents'); the raw case publishes at the agents' state rate.

    .venv/bin/python bench/scale.py                       # 8,16,32 at 20 and 10 Hz, ~6 min
    .venv/bin/python bench/scale.py --sizes 32,64 --rates 10 --duration 20
    .venv/bin/python bench/scale.py --state-rate 10 --rates 20
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median
from typing import Any

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (
    ROOT,
    SCOUTING_OFF,
    LatestTelemetry,
    agent_argv,
    client_conf,
    free_port,
    swarm_toml,
)

from swarmform.config.models import default_state_rate_hz
from swarmform.deploy.launch import (
    ROUTER_READY_LINE,
    LaunchNetwork,
    ProcessGroup,
    network_argv,
    swarmform_argv,
    wait_for_ready,
)

REPORT_TIMEOUT_S = 120.0
"""Until every agent of a case reported once (64 processes importing on 2 cores is slow)."""


def state_payload_bytes() -> int:
    """Size of an encoded AgentState as an agent on a sim vehicle sends it."""
    from codec import messages  # bench/codec.py's representative state

    from swarmform.transport.codec import encode

    return len(encode(messages()[0][1]))  # type: ignore[arg-type]


class Usage:
    """CPU seconds and RSS of a set of processes, differenced over a window."""

    def __init__(self, pids: list[int]) -> None:
        self.procs = [psutil.Process(pid) for pid in pids]
        self.cpu0 = [self._cpu(p) for p in self.procs]
        self.t0 = time.monotonic()

    @staticmethod
    def _cpu(p: psutil.Process) -> float:
        try:
            t = p.cpu_times()
            return float(t.user + t.system)
        except psutil.Error:
            return float("nan")

    def read(self) -> tuple[list[float], list[float]]:
        """(CPU % of a core, RSS MiB) of each process over the window so far."""
        elapsed_s = time.monotonic() - self.t0
        cpu = [
            100.0 * (self._cpu(p) - c0) / elapsed_s
            for p, c0 in zip(self.procs, self.cpu0, strict=True)
        ]
        rss = []
        for p in self.procs:
            try:
                rss.append(p.memory_info().rss / 2**20)
            except psutil.Error:
                rss.append(float("nan"))
        return cpu, rss


def start_router(group: ProcessGroup) -> tuple[str, int]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = group.start("router", swarmform_argv("router", "--listen", endpoint))
    if not wait_for_ready(router, ROUTER_READY_LINE, 30.0):
        raise RuntimeError("the router did not come up")
    return endpoint, router.process.pid


def agents_case(
    n: int, rate_hz: float, state_rate_hz: float | None, duration_s: float, peer: bool = False
) -> dict[str, Any]:
    from swarmform.config import load_config
    from swarmform.console.status import STATE_LATENCY_KEY
    from swarmform.transport.bus import Bus

    name = f"scale{free_port()}"
    tmp = Path(tempfile.mkdtemp(prefix="swarmform-scale-"))
    config_path = tmp / "swarm.toml"
    config_path.write_text(swarm_toml(name, n, rate_hz, state_rate_hz))
    config = load_config(config_path)
    group = ProcessGroup(tmp / "logs")
    try:
        ids = config.swarm.agent_ids
        router_pids: list[int] = []
        if peer:
            network = LaunchNetwork.peer_mesh(config.network, ids)
        else:
            endpoint, router_pid = start_router(group)
            router_pids = [router_pid]
            network = LaunchNetwork.via_router(config.network, ids, endpoint, False)
        agents = [
            group.start(
                agent_id,
                agent_argv(
                    config_path, agent_id, "--insecure", *network_argv(network.agents[agent_id])
                ),
            )
            for agent_id in config.swarm.agent_ids
        ]
        latest = LatestTelemetry()
        probe = network.observers.model_copy()
        with Bus(probe, swarm=name, node_id="scale", members=config.swarm.agent_ids) as bus:
            bus.subscribe_telemetry(latest)
            latest.wait_for(n, REPORT_TIMEOUT_S, poll_s=0.2)
            time.sleep(3.0)  # let the last-started agents settle into their loops
            start = latest.counters()
            usage = Usage([a.process.pid for a in agents] + router_pids)
            time.sleep(duration_s)
            cpu, rss = usage.read()
            time.sleep(2.5)  # the telemetry covering the end of the window
            final = latest.snapshot()
    finally:
        group.stop_all()
    ticks = sum(final[k].tick - start[k][0] for k in final if k in start)
    missed = sum(final[k].missed_ticks - start[k][1] for k in final if k in start)
    lat = [t.links[STATE_LATENCY_KEY] for t in final.values() if STATE_LATENCY_KEY in t.links]
    return {
        "case": "agents",
        "net": "peer" if peer else "router",
        "n": n,
        "rate_hz": rate_hz,
        "state_rate_hz": state_rate_hz or default_state_rate_hz(rate_hz),
        "reporting": len(start),
        "missed_pct": 100.0 * missed / max(1, ticks + missed),
        "latency_p50_ms": 1e3 * median(x["p50_s"] for x in lat) if lat else float("nan"),
        "latency_p99_ms": 1e3 * median(x["p99_s"] for x in lat) if lat else float("nan"),
        "cpu_pct": median(cpu[:n]),
        "rss_mib": median(rss[:n]),
        "router_cpu_pct": cpu[n] if router_pids else float("nan"),
    }


RAW_NODE = """
import json, sys, time, zenoh
conf = zenoh.Config.from_json5(sys.argv[1])
me, rate_hz = sys.argv[2], float(sys.argv[3])
size, duration_s = int(sys.argv[4]), float(sys.argv[5])
lat, ticks, missed = [], 0, 0
with zenoh.open(conf) as s:
    def cb(sample):
        now = time.monotonic()
        if not str(sample.key_expr).endswith("/" + me):
            lat.append(now - float(bytes(sample.payload.to_bytes())[:20]))
    sub = s.declare_subscriber("rawscale/*", cb)
    pub = s.declare_publisher("rawscale/" + me, congestion_control=zenoh.CongestionControl.DROP,
                              express=True)
    period = 1.0 / rate_hz
    print("ready", flush=True)
    sys.stdin.readline()  # go: every node is up
    begin = time.monotonic()
    measure = begin + 3.0
    nxt = begin
    while time.monotonic() < measure + duration_s:
        now = time.monotonic()
        if now >= measure and not ticks and not missed:
            del lat[:]
        pub.put(f"{now:20.9f}".encode() + b"x" * (size - 20))
        nxt += period
        late = time.monotonic() - nxt
        if now >= measure:
            ticks += 1
        if late > 0:  # the loop fell behind: skip whole periods, as run_periodic does
            skipped = int(late // period) + 1
            nxt += skipped * period
            missed += skipped if now >= measure else 0
        time.sleep(max(0.0, nxt - time.monotonic()))
    time.sleep(0.5)
print(json.dumps({"lat": lat, "ticks": ticks, "missed": missed}))
"""


def raw_case(
    n: int, rate_hz: float, size: int, duration_s: float, peer: bool = False
) -> dict[str, Any]:
    """Plain zenoh-python in the agents' pattern, N processes: through a router, or as a peer
    mesh (each listens on its own port and dials the ones started before it)."""
    tmp = Path(tempfile.mkdtemp(prefix="swarmform-scale-raw-"))
    group = ProcessGroup(tmp / "logs")
    nodes: list[Any] = []
    try:
        router_pids: list[int] = []
        if peer:
            eps = [f"tcp/127.0.0.1:{free_port()}" for _ in range(n)]
            confs = [
                json.dumps(
                    {
                        "mode": "peer",
                        "listen": {"endpoints": [eps[i]]},
                        "connect": {"endpoints": eps[:i]},
                        **SCOUTING_OFF,
                    }
                )
                for i in range(n)
            ]
        else:
            endpoint, router_pid = start_router(group)
            router_pids = [router_pid]
            confs = [json.dumps(client_conf(endpoint))] * n

        nodes = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    RAW_NODE,
                    confs[i],
                    f"n{i}",
                    str(rate_hz),
                    str(size),
                    str(duration_s),
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
            )
            for i in range(n)
        ]
        for node in nodes:
            assert node.stdout is not None
            node.stdout.readline()
        for node in nodes:
            assert node.stdin is not None
            node.stdin.write(b"go\n")
            node.stdin.flush()
        time.sleep(3.0)
        usage = Usage([p.pid for p in nodes] + router_pids)
        time.sleep(duration_s)
        cpu, rss = usage.read()
        lat: list[float] = []
        ticks = missed = 0
        for node in nodes:
            out, _ = node.communicate(timeout=duration_s + 60)
            result = json.loads(out.splitlines()[-1])
            lat += result["lat"]
            ticks += result["ticks"]
            missed += result["missed"]
    finally:
        for node in nodes:
            if node.poll() is None:
                node.kill()
                node.wait()
        group.stop_all()
    lat.sort()
    return {
        "case": "raw",
        "net": "peer" if peer else "router",
        "n": n,
        "rate_hz": rate_hz,
        "missed_pct": 100.0 * missed / max(1, ticks + missed),
        "latency_p50_ms": 1e3 * lat[len(lat) // 2] if lat else float("nan"),
        "latency_p99_ms": 1e3 * lat[int(0.99 * len(lat))] if lat else float("nan"),
        "cpu_pct": median(cpu[:n]),
        "rss_mib": median(rss[:n]),
        "router_cpu_pct": cpu[n] if router_pids else float("nan"),
    }


HEADER = (
    f"{'case':<7}{'net':>7}{'N':>4}{'Hz':>5}{'stHz':>5}{'rep':>5}{'missed%':>9}{'lat50 ms':>10}"
    f"{'lat99 ms':>10}{'CPU%/p':>8}{'RSS MiB':>9}{'rtrCPU%':>9}{'x raw50':>9}{'x rawCPU':>9}"
)


def print_row(row: dict[str, Any], raw: dict[str, Any] | None) -> None:
    ratios = ""
    if raw is not None:
        ratios = (
            f"{row['latency_p50_ms'] / raw['latency_p50_ms']:>9.2f}"
            f"{row['cpu_pct'] / raw['cpu_pct']:>9.2f}"
        )
    print(
        f"{row['case']:<7}{row['net']:>7}{row['n']:>4}{row['rate_hz']:>5.0f}"
        f"{row.get('state_rate_hz', row['rate_hz']):>5.0f}{row.get('reporting', row['n']):>5}"
        f"{row['missed_pct']:>9.2f}{row['latency_p50_ms']:>10.2f}{row['latency_p99_ms']:>10.2f}"
        f"{row['cpu_pct']:>8.1f}{row['rss_mib']:>9.0f}{row['router_cpu_pct']:>9.1f}{ratios}",
        flush=True,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="8,16,32", help="agent counts, e.g. 8,16,32,64")
    parser.add_argument("--peer-sizes", default="8,16", help="peer-mesh agent counts ('' for none)")
    parser.add_argument("--rates", default="20,10", help="control rates (Hz)")
    parser.add_argument("--state-rate", type=float, default=None, help="controller.state_rate_hz")
    parser.add_argument("--duration", type=float, default=12.0, help="measured seconds per case")
    parser.add_argument("--no-raw", action="store_true", help="skip the raw zenoh-python cases")
    parser.add_argument("--out", default="out/bench_scale.json")
    args = parser.parse_args()
    os.chdir(ROOT)
    size = state_payload_bytes()
    print(f"AgentState payload: {size} bytes; load average {os.getloadavg()[0]:.1f}", flush=True)
    print(HEADER, flush=True)
    rows = []
    cases = [(int(s), False) for s in args.sizes.split(",") if s]
    cases += [(int(s), True) for s in args.peer_sizes.split(",") if s]
    for rate_hz in (float(r) for r in args.rates.split(",")):
        for n, peer in cases:
            state_hz = args.state_rate or default_state_rate_hz(rate_hz)
            raw = None if args.no_raw else raw_case(n, state_hz, size, args.duration, peer)
            if raw is not None:
                rows.append(raw)
                print_row(raw, None)
            row = agents_case(n, rate_hz, args.state_rate, args.duration, peer)
            rows.append(row)
            print_row(row, raw)
    out = ROOT / args.out
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
