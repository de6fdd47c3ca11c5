"""What a non-member's flood costs the agents: missed ticks and CPU, quiet vs flooded.

N agent processes (`swarmform agent --autostart --insecure`, sim vehicles, through a plain
router: the transport's own defences with no access control in front of them) fly for
--duration seconds undisturbed, then for --duration seconds while this process publishes
--rate valid AgentStates per second on the state key of an id that is not in the swarm
config (`intruder`). Reported per window, from the agents' own telemetry and /proc: missed
ticks, tick-start jitter p99, CPU % per agent and of the router, and how many samples the
agents' buses counted as `non_member` (dropped before decoding).

--root runs the agents from another checkout (same interpreter and dependencies), so the
receive-side filter can be compared with the code before it, on the same machine:

    .venv/bin/python bench/flood.py                               # this checkout
    .venv/bin/python bench/flood.py --root ../main                # e.g. before the filter
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from statistics import median
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import zenoh  # noqa: E402
from common import (  # noqa: E402
    LatestTelemetry,
    agent_argv,
    client_conf,
    free_port,
    proc_usage,
    start_plain_router,
    stop_processes,
    swarm_toml,
)

from swarmform.config.network import NetworkConfig  # noqa: E402
from swarmform.transport import keys  # noqa: E402
from swarmform.transport.bus import Bus  # noqa: E402
from swarmform.transport.codec import encode  # noqa: E402
from tests.builders import agent_state  # noqa: E402

INTRUDER = "intruder"


def flood(endpoint: str, swarm: str, rate_hz: float, stop: threading.Event) -> list[int]:
    """Publish valid states of INTRUDER at `rate_hz` (in bursts every 10 ms) until `stop`."""
    sent = [0]
    payload = encode(agent_state(INTRUDER, 1, eta=(0.0, 5.0, 5.0, 0.0, 0.0)))
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(client_conf(endpoint))))

    def run() -> None:
        pub = session.declare_publisher(
            keys.state_key(swarm, INTRUDER), congestion_control=zenoh.CongestionControl.DROP
        )
        burst = max(1, round(rate_hz / 100.0))
        next_s = time.monotonic()
        while not stop.is_set():
            for _ in range(burst):
                pub.put(payload)
            sent[0] += burst
            next_s += burst / rate_hz
            time.sleep(max(0.0, next_s - time.monotonic()))
        session.close()  # type: ignore[no-untyped-call]

    threading.Thread(target=run, daemon=True).start()
    return sent


def window(
    latest: LatestTelemetry, pids: list[int], router_pid: int, duration_s: float
) -> dict[str, Any]:
    """Counters and CPU differenced over `duration_s` (plus one telemetry period)."""
    start = {
        k: (v.tick, v.missed_ticks, v.rejected.get("non_member", 0))
        for k, v in latest.snapshot().items()
    }
    cpu0 = [proc_usage(p)[0] for p in pids]
    router0 = proc_usage(router_pid)[0]
    t0 = time.monotonic()
    time.sleep(duration_s)
    elapsed_s = time.monotonic() - t0
    cpu = [proc_usage(p)[0] - c for p, c in zip(pids, cpu0, strict=True)]
    router_cpu = proc_usage(router_pid)[0] - router0
    time.sleep(1.2)  # one more telemetry period
    final = latest.snapshot()
    ticks = sum(final[k].tick - start[k][0] for k in start)
    missed = sum(final[k].missed_ticks - start[k][1] for k in start)
    non_member = sum(final[k].rejected.get("non_member", 0) - start[k][2] for k in start)
    return {
        "missed_ticks": missed,
        "missed_pct": 100.0 * missed / max(1, ticks + missed),
        "jitter_p99_ms": 1e3 * max(t.tick_jitter_p99_s for t in final.values()),
        "cpu_pct_per_agent": 100.0 * median(cpu) / elapsed_s,
        "router_cpu_pct": 100.0 * router_cpu / elapsed_s,
        "non_member_per_agent": non_member / max(1, len(start)),
        "rejected": {k: dict(v.rejected) for k, v in final.items()},
    }


def run(root: Path, n: int, rate_hz: float, flood_hz: float, duration_s: float) -> dict[str, Any]:
    name = f"flood{free_port()}"
    tmp = Path(tempfile.mkdtemp())
    config = tmp / "swarm.toml"
    config.write_text(swarm_toml(name, n, rate_hz))
    env = {**os.environ, "PYTHONPATH": str(root)}
    quiet = subprocess.DEVNULL
    router, endpoint = start_plain_router(env=env, cwd=root)
    procs = [router]
    stop = threading.Event()
    try:
        net = ["--mode", "client", "--connect", endpoint]
        insecure = ["--insecure"] if (root / "swarmform/security/process.py").exists() else []
        for i in range(n):
            argv = agent_argv(config, f"a{i}", *net, *insecure)
            procs.append(subprocess.Popen(argv, stdout=quiet, stderr=quiet, env=env, cwd=root))
        latest = LatestTelemetry()
        probe = NetworkConfig(mode="client", connect=[endpoint])
        with Bus(probe, swarm=name, node_id="bench") as bus:
            bus.subscribe_telemetry(latest)
            latest.wait_for(n, 60.0)
            time.sleep(2.0)
            pids = [p.pid for p in procs[1:]]
            calm = window(latest, pids, router.pid, duration_s)
            sent = flood(endpoint, name, flood_hz, stop)
            time.sleep(1.0)
            sent_before = sent[0]
            flooded = window(latest, pids, router.pid, duration_s)
            flooded["flood_sent_per_s"] = (sent[0] - sent_before) / (duration_s + 1.2)
    finally:
        stop.set()
        stop_processes(procs)
    return {"root": str(root), "quiet": calm, "flood": flooded}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="checkout the agents run from")
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--rate-hz", type=float, default=10.0, help="agents' control rate")
    parser.add_argument("--flood-hz", type=float, default=5000.0, help="intruder's states/s")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per window")
    args = parser.parse_args()
    result = run(args.root.resolve(), args.agents, args.rate_hz, args.flood_hz, args.duration)
    print(f"agents from {result['root']}: N = {args.agents} at {args.rate_hz:g} Hz")
    print(
        f"{'window':<8}{'missed':>8}{'missed%':>9}{'jit99 ms':>10}{'CPU%/ag':>9}{'router%':>9}"
        f"{'non_member/ag':>15}"
    )
    for label in ("quiet", "flood"):
        w = result[label]
        print(
            f"{label:<8}{w['missed_ticks']:>8}{w['missed_pct']:>9.2f}{w['jitter_p99_ms']:>10.2f}"
            f"{w['cpu_pct_per_agent']:>9.1f}{w['router_cpu_pct']:>9.1f}"
            f"{w['non_member_per_agent']:>15.0f}"
        )
    print(f"flood sent: {result['flood']['flood_sent_per_s']:.0f} states/s")
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    (out / f"bench_flood_{Path(result['root']).name}.json").write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
