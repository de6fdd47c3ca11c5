"""Cost of security: state latency and CPU with mTLS + ACL vs plain TCP, and of signatures.

Part 1 (transport). For N in --sizes and each mode of --modes (none: plain TCP, no access
control; usrpwd: TCP, user/password and the generated access control, so the ACL's own cost
shows; mtls: TLS with mutual authentication and the access control), one `swarmform router`
subprocess and N raw zenoh-python processes in the agents' pattern: each publishes its own
state key (swarmform/<swarm>/agent/<id>/state) at --rate-hz with an AgentState-sized payload
and the bus's state QoS (best effort, drop, interactive-high, express) and subscribes to
every agent's state, through the router, each speaking as its own member (`session_config`).
Reported per case: one-way latency p50/p99 (put -> other process's callback, host monotonic
clock), CPU % per publisher process (getrusage over the measured window) and of the router
(/proc); then the ratios against plain TCP, measured in the same run with the cases
interleaved. Raw sessions: no swarmform codec or control step, so the CPU ratio is
the transport's own; an agent's total CPU is larger and its ratio smaller.

Part 2 (signatures). Ed25519 sign and verify µs per message (`swarmform.security.signing`)
on the same payload, and what an agent at N = 16, --rate-hz would spend: it signs rate_hz
and verifies (N - 1) x rate_hz messages per second. Compared with an agent's CPU estimated
in the same run as the publisher process's CPU at the largest N over plain TCP plus rate_hz
control steps (`swarmform.core.step` on bench/step.py's scenario, constraint set "all"):
no codec, telemetry or vehicle work, so the estimate is low and the share an upper bound.

    .venv/bin/python bench/security.py                  # N = 4, 16; 10 s per case
    .venv/bin/python bench/security.py --duration 5 --repeats 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from statistics import median
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT, free_port, proc_cpu_s, wait_port

from swarmform.config import SwarmConfig, load_config_text
from swarmform.config.network import NetworkConfig
from swarmform.config.security import SecurityConfig
from swarmform.security import (
    Identity,
    Signer,
    Verifier,
    default_identities,
    init_keystore,
    router_session_config,
    session_config,
    write_zenoh_config,
)
from swarmform.transport import keys

PAYLOAD_BYTES = 400

NODE = textwrap.dedent(
    """
    import json, resource, sys, time, zenoh
    cfg, me, pattern = zenoh.Config.from_file(sys.argv[1]), sys.argv[2], sys.argv[3]
    duration_s, rate_hz = float(sys.argv[4]), float(sys.argv[5])
    lat = []
    with zenoh.open(cfg) as s:
        def cb(sample):
            now = time.monotonic()
            if str(sample.key_expr) != me:
                lat.append(now - float(sample.payload.to_bytes()[:20]))
        sub = s.declare_subscriber(pattern, cb)
        pub = s.declare_publisher(me, congestion_control=zenoh.CongestionControl.DROP,
                                  reliability=zenoh.Reliability.BEST_EFFORT,
                                  priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        period = 1.0 / rate_hz
        warm_end = time.monotonic() + 2.0
        nxt = time.monotonic()
        while time.monotonic() < warm_end:  # let every route settle before measuring
            pub.put(f"{time.monotonic():20.9f}".encode() + b"x" * 380)
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
        del lat[:]
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        end = t0 + duration_s
        while time.monotonic() < end:
            pub.put(f"{time.monotonic():20.9f}".encode() + b"x" * 380)
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
        r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        time.sleep(0.3)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    print(json.dumps({"lat": lat, "cpu_pct": 100.0 * cpu / (t1 - t0)}))
    """
)


def swarm_of(n: int) -> SwarmConfig:
    agents = "".join(f'[[swarm.agents]]\nid = "uav{i + 1}"\n' for i in range(n))
    return load_config_text(
        f'[swarm]\nname = "bench"\n{agents}[controller]\nnormalise_consensus = true\n'
    ).swarm


def run_case(
    n: int, mode: str, key_dir: Path, work: Path, duration_s: float, rate_hz: float
) -> dict[str, Any]:
    swarm = swarm_of(n)
    security = SecurityConfig(mode=mode, key_dir=str(key_dir))  # type: ignore[arg-type]
    port = free_port()
    router_cfg = router_session_config(
        NetworkConfig(router_listen=[f"tcp/127.0.0.1:{port}"]), security, swarm, key_dir
    )
    router_file = write_zenoh_config(router_cfg, work / f"router-{mode}-{n}.json5")
    router = subprocess.Popen(
        [sys.executable, "-m", "swarmform.apps.cli", "router", "--zenoh-config", str(router_file)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
    )
    nodes: list[subprocess.Popen[bytes]] = []
    try:
        wait_port(port, 20.0)
        net = NetworkConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
        for agent_id in swarm.agent_ids:
            cfg = session_config(net, security, Identity.agent(agent_id), swarm, key_dir)
            file = write_zenoh_config(cfg, work / f"{agent_id}-{mode}-{n}.json5")
            argv = [
                str(file),
                keys.state_key(swarm.name, agent_id),
                keys.all_states_key(swarm.name),
                str(duration_s),
                str(rate_hz),
            ]
            nodes.append(
                subprocess.Popen(
                    [sys.executable, "-c", NODE, *argv],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.DEVNULL,
                )
            )
        time.sleep(2.0)  # the nodes' warm-up
        router_cpu0, t0 = proc_cpu_s(router.pid), time.monotonic()
        results = [json.loads(node.communicate(timeout=duration_s + 60)[0]) for node in nodes]
        router_cpu_pct = 100.0 * (proc_cpu_s(router.pid) - router_cpu0) / (time.monotonic() - t0)
    finally:
        for node in nodes:
            if node.poll() is None:
                node.kill()
        router.send_signal(signal.SIGTERM)
        router.wait(10)
    lat = sorted(x for r in results for x in r["lat"])
    expected = n * (n - 1) * rate_hz * duration_s
    return {
        "mode": mode,
        "n": n,
        "samples": len(lat),
        "delivered_pct": 100.0 * len(lat) / expected,
        "p50_ms": 1e3 * lat[len(lat) // 2] if lat else float("nan"),
        "p99_ms": 1e3 * lat[int(0.99 * len(lat))] if lat else float("nan"),
        "cpu_pct_per_publisher": median(r["cpu_pct"] for r in results),
        "router_cpu_pct": router_cpu_pct,
    }


def time_us(fn: Any, count: int) -> float:
    """Median CPU µs per call over 5 batches of ``count`` calls (process CPU time, not wall
    time: the machine is shared, and the question is what the work costs an agent's CPU)."""
    batches = []
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(count):
            fn()
        batches.append((time.process_time() - t0) / count * 1e6)
    return median(batches)


def signatures(key_dir: Path) -> dict[str, float]:
    from swarmform.security import load_keystore

    store = load_keystore(key_dir)
    signer = Signer.from_keystore(store, Identity.agent("uav1"))
    verifier = Verifier.from_keystore(store)
    key, payload = keys.state_key("bench", "uav1"), os.urandom(PAYLOAD_BYTES)
    signature = signer.sign(key, payload)
    assert verifier.verify("agent.uav1", key, payload, signature)
    return {
        "sign_us": time_us(lambda: signer.sign(key, payload), 2000),
        "verify_us": time_us(lambda: verifier.verify("agent.uav1", key, payload, signature), 2000),
    }


def step_us(n: int) -> float:
    """Median µs of one agent's control step at N = n (bench/step.py's scenario)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_step", ROOT / "bench" / "step.py")
    assert spec is not None and spec.loader is not None
    bench_step = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_step)
    from swarmform.core import Formation, step

    base, radii, inputs, xi = bench_step.scenario(n)
    params = bench_step.params_for(n, xi, "all", "exact")
    formation = Formation(base, radii)
    return time_us(lambda: step(formation, params, inputs[0]), 50)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="measured seconds per case")
    parser.add_argument("--sizes", default="4,16")
    parser.add_argument("--rate-hz", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=1, help="interleaved runs per case")
    parser.add_argument("--modes", default="none,usrpwd,mtls", help="security modes to run")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    modes = ["none", *(m for m in args.modes.split(",") if m != "none")]
    self_cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    with tempfile.TemporaryDirectory(prefix="swarmform-bench-security-") as tmp:
        work = Path(tmp)
        key_dir = work / "keys"
        init_keystore(key_dir, "bench", default_identities(swarm_of(max(sizes))))
        rows: dict[tuple[str, int], list[dict[str, Any]]] = {}
        print(
            f"{'transport':<10}{'N':>4}{'lat50 ms':>10}{'lat99 ms':>10}{'deliv%':>8}"
            f"{'CPU%/pub':>10}{'router%':>9}",
            flush=True,
        )
        for _ in range(args.repeats):
            for n in sizes:
                for mode in modes:
                    row = run_case(n, mode, key_dir, work, args.duration, args.rate_hz)
                    rows.setdefault((mode, n), []).append(row)
                    name = {"none": "tcp", "usrpwd": "tcp+pw+acl", "mtls": "mtls+acl"}[mode]
                    print(
                        f"{name:<10}{n:>4}{row['p50_ms']:>10.2f}{row['p99_ms']:>10.2f}"
                        f"{row['delivered_pct']:>8.1f}{row['cpu_pct_per_publisher']:>10.1f}"
                        f"{row['router_cpu_pct']:>9.1f}",
                        flush=True,
                    )
        print("\nagainst plain tcp (median over repeats):")
        summary: dict[str, Any] = {"cases": {f"{m}-{n}": r for (m, n), r in rows.items()}}
        for mode in modes[1:]:
            for n in sizes:
                ratio = {
                    field: median(r[field] for r in rows[(mode, n)])
                    / median(r[field] for r in rows[("none", n)])
                    for field in ("p50_ms", "cpu_pct_per_publisher", "router_cpu_pct")
                }
                summary[f"ratio-{mode}-{n}"] = ratio
                print(
                    f"  {mode:<7} N = {n:>2}: latency p50 x{ratio['p50_ms']:.2f}, CPU per "
                    f"publisher x{ratio['cpu_pct_per_publisher']:.2f}, router CPU "
                    f"x{ratio['router_cpu_pct']:.2f}"
                )
        sig = signatures(key_dir)
        n = max(sizes)
        per_s = args.rate_hz * sig["sign_us"] + (n - 1) * args.rate_hz * sig["verify_us"]
        publisher_pct = median(r["cpu_pct_per_publisher"] for r in rows[("none", n)])
        control_us = step_us(n)
        agent_pct = publisher_pct + args.rate_hz * control_us / 1e4
        sig_pct = per_s / 1e4  # µs per second -> % of one core
        summary["signatures"] = {
            **sig,
            "cpu_pct_at_n": sig_pct,
            "publisher_cpu_pct": publisher_pct,
            "step_us": control_us,
            "agent_cpu_pct_estimate": agent_pct,
        }
        print(
            f"\nEd25519: sign {sig['sign_us']:.1f} µs, verify {sig['verify_us']:.1f} µs per "
            f"{PAYLOAD_BYTES}-byte message.\nAt N = {n}, {args.rate_hz:g} Hz an agent signs "
            f"{args.rate_hz:g}/s and verifies {(n - 1) * args.rate_hz:g}/s: {sig_pct:.2f} % of a "
            f"core.\nAgent CPU estimate: publisher {publisher_pct:.1f} % + {args.rate_hz:g} steps "
            f"x {control_us:.0f} µs = {agent_pct:.1f} % -> signatures would add "
            f"{100 * sig_pct / agent_pct:.0f} % to it"
        )
    (ROOT / "out").mkdir(exist_ok=True)
    (ROOT / "out" / "bench_security.json").write_text(json.dumps(summary, indent=2, default=str))
    used = resource.getrusage(resource.RUSAGE_SELF).ru_utime - self_cpu0.ru_utime
    print(f"(bench process CPU {used:.1f} s; results in out/bench_security.json)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
