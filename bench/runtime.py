"""Runtime benchmark: N real agent processes over Zenoh, through a router and as a peer mesh.

For each case it starts N `swarmform agent --autostart` processes on `sim://` vehicles
(plus a router for the router cases), lets them fly for `--duration` seconds, and reads
back from every agent's own telemetry: ticks, missed ticks, tick-start jitter p99 and the
state latency it measured (send → its receive callback, both on the host's monotonic
clock); CPU % and RSS per agent from /proc. The baseline, measured in the same run: raw
zenoh-python one-way latency among 4 plain processes in the agents' pattern (each publishes
its own key at 20 Hz with AgentState's payload size and subscribes to all), through a router
and peer to peer.

Security column: every router case at N in --secure-sizes (default 4 and 16) also runs with
mTLS and the generated access control (`launch`'s default: a `swarmform router --security
mtls` enforcing the ACL, every agent speaking as its own identity, keys issued for the run),
right after the same case over plain TCP, and the table gives its latency p50 and CPU per
agent as ratios of that plain case ("x tcp50", "x tcpCPU"); --repeats runs each such pair
several times (interleaved) and reports the medians, since a shared machine drifts.

    .venv/bin/python bench/runtime.py                 # the full table (about 7 minutes)
    .venv/bin/python bench/runtime.py --duration 10   # quicker
    .venv/bin/python bench/runtime.py --sizes 4,16 --no-peer --repeats 3   # security only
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (
    ROOT,
    SCOUTING_OFF,
    LatestTelemetry,
    agent_argv,
    client_conf,
    free_port,
    proc_usage,
    start_plain_router,
    stop_processes,
    swarm_toml,
)


def run_case(
    n: int, rate_hz: float, via_router: bool, duration_s: float, secure: bool = False
) -> dict[str, Any]:
    from swarmform.config import load_config
    from swarmform.config.network import NetworkConfig
    from swarmform.console.status import STATE_LATENCY_KEY
    from swarmform.security import Identity, Role, default_identities, init_keystore
    from swarmform.security.process import effective_security, process_config
    from swarmform.transport.bus import Bus

    name = f"bench{free_port()}"
    tmp = Path(tempfile.mkdtemp())
    config = tmp / "swarm.toml"
    config.write_text(swarm_toml(name, n, rate_hz))
    swarm_config = load_config(config)
    security_argv = ["--insecure"]
    if secure:  # what `launch` does by default: keys for the run, mTLS and the ACL
        key_dir = tmp / "keys"
        init_keystore(key_dir, name, default_identities(swarm_config.swarm), days=1, ca_days=1)
        security_argv = ["--security", "mtls", "--key-dir", str(key_dir)]
    security, key_dir_used = effective_security(
        swarm_config.security,
        config,
        mode="mtls" if secure else "none",
        key_dir=tmp / "keys" if secure else None,
    )
    procs: list[subprocess.Popen[bytes]] = []
    try:
        if via_router:
            router_argv = ["--config", str(config), *security_argv] if secure else []
            router, endpoint = start_plain_router(*router_argv)
            procs.append(router)
            nets = [["--mode", "client", "--connect", endpoint, *security_argv]] * n
            probe_net = NetworkConfig(mode="client", connect=[endpoint])
        else:
            ports = [free_port() for _ in range(n)]
            eps = [f"tcp/127.0.0.1:{p}" for p in ports]
            # Each peer dials the previous ones; gossip completes the mesh.
            nets = [
                ["--mode", "peer", "--listen", eps[i], *security_argv]
                + [x for e in eps[:i] for x in ("--connect", e)]
                for i in range(n)
            ]
            probe_net = NetworkConfig(mode="peer", connect=eps[:1])
        probe = process_config(
            probe_net, security, key_dir_used, Identity(Role.MONITOR), swarm_config.swarm
        )
        agents = []
        for i in range(n):
            agents.append(
                subprocess.Popen(
                    agent_argv(config, f"a{i}", *nets[i]),
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        procs += agents
        latest = LatestTelemetry()
        with Bus(probe, swarm=name, node_id="bench") as bus:
            bus.subscribe_telemetry(latest)
            latest.wait_for(n, 60.0)
            # Measure a window after start-up: counters and CPU are differenced.
            start = latest.counters()
            cpu0 = [proc_usage(p.pid)[0] for p in agents]
            t0 = time.monotonic()
            time.sleep(duration_s)
            elapsed_s = time.monotonic() - t0
            usage = [proc_usage(p.pid) for p in agents]
            time.sleep(1.5)  # one more telemetry period
            final = latest.snapshot()
    finally:
        stop_processes(procs)
    ticks = sum(final[k].tick - start.get(k, (0, 0))[0] for k in final)
    missed = sum(final[k].missed_ticks - start.get(k, (0, 0))[1] for k in final)
    p50 = [
        t.links[STATE_LATENCY_KEY]["p50_s"] for t in final.values() if STATE_LATENCY_KEY in t.links
    ]
    p99 = [
        t.links[STATE_LATENCY_KEY]["p99_s"] for t in final.values() if STATE_LATENCY_KEY in t.links
    ]
    return {
        "n": n,
        "rate_hz": rate_hz,
        "transport": "router" if via_router else "peer",
        "security": "mtls" if secure else "tcp",
        "agents_reporting": len(final),
        "missed_pct": 100.0 * missed / max(1, ticks + missed),
        "jitter_p99_ms": 1e3 * max(t.tick_jitter_p99_s for t in final.values()),
        "latency_p50_ms": 1e3 * median(p50) if p50 else float("nan"),
        "latency_p99_ms": 1e3 * max(p99) if p99 else float("nan"),
        "cpu_pct_per_agent": 100.0
        * median(u[0] - c for u, c in zip(usage, cpu0, strict=True))
        / elapsed_s,
        "rss_mib_per_agent": median(u[1] for u in usage),
    }


RAW_NODE = """
import sys, time, json, zenoh
conf = zenoh.Config.from_json5(sys.argv[1])
me, duration_s, rate_hz = sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
lat = []
with zenoh.open(conf) as s:
    def cb(sample):
        now = time.monotonic()
        if not str(sample.key_expr).endswith("/" + me):
            lat.append(now - float(bytes(sample.payload.to_bytes())[:20]))
    sub = s.declare_subscriber("rawbench/*", cb)
    pub = s.declare_publisher("rawbench/" + me, congestion_control=zenoh.CongestionControl.DROP,
                              express=True)
    time.sleep(1.5)
    del lat[:]
    end = time.monotonic() + duration_s
    period = 1.0 / rate_hz
    nxt = time.monotonic()
    while time.monotonic() < end:
        pub.put(f"{time.monotonic():20.9f}".encode() + b"x" * 380)
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    time.sleep(0.5)
print(json.dumps(lat))
"""


def raw_zenoh(via_router: bool, n: int, duration_s: float, rate_hz: float) -> dict[str, Any]:
    """Plain zenoh-python in the agents' pattern: N processes, each publishing its own key
    at `rate_hz` (a payload of AgentState's size) and subscribing to everyone's; one-way
    latency from each put to every other process's callback. No swarmform code involved."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        if via_router:
            router, endpoint = start_plain_router()
            procs.append(router)
            confs = [client_conf(endpoint)] * n
        else:
            eps = [f"tcp/127.0.0.1:{free_port()}" for _ in range(n)]
            confs = [
                {
                    "mode": "peer",
                    "listen": {"endpoints": [eps[i]]},
                    "connect": {"endpoints": eps[:i]},
                }
                for i in range(n)
            ]
        nodes = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    RAW_NODE,
                    json.dumps({**confs[i], **SCOUTING_OFF}),
                    f"n{i}",
                    str(duration_s),
                    str(rate_hz),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
            )
            for i in range(n)
        ]
        lat: list[float] = []
        for node in nodes:
            out, _ = node.communicate(timeout=duration_s + 30)
            lat += json.loads(out)
    finally:
        stop_processes(procs, 10.0)
    lat.sort()
    return {
        "transport": "router" if via_router else "peer",
        "samples": len(lat),
        "latency_p50_ms": 1e3 * lat[len(lat) // 2] if lat else float("nan"),
        "latency_p99_ms": 1e3 * lat[int(0.99 * len(lat))] if lat else float("nan"),
    }


def print_row(row: dict[str, Any], raw50_ms: float, plain: dict[str, Any] | None) -> None:
    ratio = row["latency_p50_ms"] / raw50_ms
    versus = ""
    if plain is not None:
        lat = row["latency_p50_ms"] / plain["latency_p50_ms"]
        cpu = row["cpu_pct_per_agent"] / plain["cpu_pct_per_agent"]
        versus = f"{lat:>9.2f}{cpu:>9.2f}"
    print(
        f"{row['transport']:<10}{row['security']:<6}{row['n']:>4}{row['rate_hz']:>6.0f}"
        f"{row['missed_pct']:>9.2f}{row['jitter_p99_ms']:>10.2f}{row['latency_p50_ms']:>10.2f}"
        f"{row['latency_p99_ms']:>10.2f}{ratio:>8.2f}{row['cpu_pct_per_agent']:>9.1f}"
        f"{row['rss_mib_per_agent']:>9.0f}{versus}",
        flush=True,
    )


def median_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The per-field median of repeated runs of one case."""
    out = dict(rows[0])
    for key, value in rows[0].items():
        if isinstance(value, float):
            out[key] = median(r[key] for r in rows)
    out["repeats"] = len(rows)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per case")
    parser.add_argument("--sizes", default="4,16,32")
    parser.add_argument("--secure-sizes", default="4,16", help="router cases also run in mTLS")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each secured pair")
    parser.add_argument("--no-peer", action="store_true", help="skip the peer-mesh cases")
    args = parser.parse_args()
    os.chdir(ROOT)
    raw = {
        t: raw_zenoh(t == "router", 4, min(args.duration, 10.0), 20.0) for t in ("router", "peer")
    }
    for r in raw.values():
        print(
            f"raw zenoh-python {r['transport']:<6}: p50 {r['latency_p50_ms']:.2f} ms, "
            f"p99 {r['latency_p99_ms']:.2f} ms ({r['samples']} samples)",
            flush=True,
        )
    cases = [(n, 20.0) for n in (int(s) for s in args.sizes.split(","))] + [(4, 100.0)]
    secure_sizes = {int(s) for s in args.secure_sizes.split(",") if s}
    rows = []
    print(
        f"{'transport':<10}{'sec':<6}{'N':>4}{'Hz':>6}{'missed%':>9}{'jit99 ms':>10}"
        f"{'lat50 ms':>10}{'lat99 ms':>10}{'x raw50':>8}{'CPU%/ag':>9}{'RSS MiB':>9}"
        f"{'x tcp50':>9}{'x tcpCPU':>9}",
        flush=True,
    )
    for transport in ("router",) if args.no_peer else ("router", "peer"):
        raw50_ms = raw[transport]["latency_p50_ms"]
        for n, rate_hz in cases:
            via_router = transport == "router"
            if not (via_router and rate_hz == 20.0 and n in secure_sizes):
                row = run_case(n, rate_hz, via_router, args.duration)
                rows.append(row)
                print_row(row, raw50_ms, None)
                continue
            # Plain and mTLS interleaved, so both see the same machine.
            pairs = [
                (
                    run_case(n, rate_hz, True, args.duration),
                    run_case(n, rate_hz, True, args.duration, True),
                )
                for _ in range(args.repeats)
            ]
            plain, secured = median_row([p for p, _ in pairs]), median_row([s for _, s in pairs])
            rows += [plain, secured]
            print_row(plain, raw50_ms, None)
            print_row(secured, raw50_ms, plain)
    (ROOT / "out").mkdir(exist_ok=True)
    (ROOT / "out" / "bench_runtime.json").write_text(
        json.dumps({"raw": raw, "cases": rows}, indent=2)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
