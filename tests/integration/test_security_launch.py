"""Secure by default, end to end: `swarmform launch` with its own credentials, real processes.

* Through the router (the default): the corridor passes while, during the flight, a client
  without credentials and one with a certificate of another CA fail to connect, and member
  uav3 (with its real key, taken from the launch's key directory) publishes forged states
  on uav2's key, an estop on the operator's key and uav2's liveliness token. None of it
  reaches anyone: a probe speaking as `monitor` (whom the router would have forwarded them
  to, exactly like the agents) and the launch's own recorder never see them, the run
  passes, and the launcher reports the router's refusals (`security.json`).
* As a peer mesh (`--peer`, every peer enforcing the access control): the corridor passes.
* `--insecure` (no access control in front of the agents): a flood of valid states from a
  non-member id is dropped by every agent's bus before decoding, counted as `non_member`.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from swarmform.config import load_config
from swarmform.config.network import NetworkConfig
from swarmform.config.security import SecurityConfig
from swarmform.recording.mcap_io import iter_recording
from swarmform.security import Identity, Role, default_identities, init_keystore, session_config
from swarmform.transport import keys
from swarmform.transport.codec import decode, encode
from swarmform.transport.messages import AgentState, ModeCommand
from tests.builders import agent_state
from tests.conftest import free_port
from tests.integration.swarm_helpers import ROOT, metrics, swarm_config, swarmform, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(180)]

FORGED_TX_M = 777.0
"""η's x translation in every forged state: no genuine state comes near it."""


def forged_state(seq: int) -> AgentState:
    return agent_state("uav2", 10**15 + seq, eta=(0.0, 1.0, 1.0, FORGED_TX_M, 0.0))


def forged(key: str, payload: bytes, swarm: str) -> bool:
    """One of uav3's forgeries: a state on uav2's key with the forged η, or an estop."""
    parsed = keys.parse_key(key)
    if parsed is None or parsed.swarm != swarm:
        return False
    msg = decode(parsed.kind, payload, parsed.agent_id)
    if isinstance(msg, AgentState):
        return msg.sender_id == "uav2" and msg.eta[3] == FORGED_TX_M
    return isinstance(msg, ModeCommand) and msg.command == "estop"


def start_launch(config: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    argv = swarmform("launch", str(config), "--out", str(out), "--quiet", "--no-plots", *extra)
    return subprocess.Popen(
        argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def finish(launcher: subprocess.Popen[str], timeout_s: float = 120.0) -> str:
    try:
        _, stderr = launcher.communicate(timeout=timeout_s)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, stderr[-3000:]
    return stderr


def client(endpoint: str, timeout_ms: int = 2000) -> zenoh.Config:
    doc = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": timeout_ms},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return zenoh.Config.from_json5(json.dumps(doc))


class Watch:
    """Every sample of the swarm's key space a session is delivered."""

    def __init__(self, session: zenoh.Session, swarm: str) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []
        self.tokens: set[str] = set()
        self._subs = [
            session.declare_subscriber(keys.swarm_space_key(swarm), self._on_sample),
            session.liveliness().declare_subscriber(
                keys.all_alive_key(swarm), self._on_token, history=True
            ),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.tokens.add(f"{sample.key_expr} {sample.kind}")

    def count(self, key: str, payload: bytes | None = None) -> int:
        with self.lock:
            return sum(1 for k, p in self.samples if k == key and payload in (None, p))


@pytest.fixture
def attack_run(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """One secure launch through its router, attacked during the flight (module doc)."""
    swarm = f"secl{free_port()}"
    config_path = swarm_config(tmp_path, swarm)
    out = tmp_path / "run"
    port = free_port()
    launcher = start_launch(
        config_path, out, "--router-port", str(port), "--record", str(out / "run.mcap")
    )
    result: dict[str, Any] = {"swarm": swarm, "out": out, "refused_connect": 0}
    sessions: list[zenoh.Session] = []
    try:
        router_log = out / "logs" / "router.log"
        assert wait_for(
            lambda: router_log.exists() and b"router ready" in router_log.read_bytes(), 30.0
        ), "the launched router did not come up"
        key_dir = out / "keys"
        config = load_config(config_path)
        security = SecurityConfig(mode="mtls", key_dir=str(key_dir))
        net = NetworkConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"])

        # 1. No credentials, then a certificate from another CA: no session at all.
        stranger = init_keystore(tmp_path / "stranger", swarm, default_identities(config.swarm))
        for cfg in (
            client(f"tcp/127.0.0.1:{port}"),
            session_config(net, security, Identity.agent("uav3"), config.swarm, stranger.path),
        ):
            with pytest.raises(zenoh.ZError):
                zenoh.open(cfg)
            result["refused_connect"] += 1

        # 2. A probe as `monitor`, then member uav3 breaking its rights.
        probe = zenoh.open(
            session_config(net, security, Identity(Role.MONITOR), config.swarm, key_dir)
        )
        sessions.append(probe)
        watch = Watch(probe, swarm)
        uav3 = zenoh.open(
            session_config(net, security, Identity.agent("uav3"), config.swarm, key_dir)
        )
        sessions.append(uav3)
        uav2_state = keys.state_key(swarm, "uav2")
        assert wait_for(lambda: watch.count(uav2_state) > 5, 30.0), "no genuine uav2 state"
        token = uav3.liveliness().declare_token(keys.alive_key(swarm, "uav2"))
        estop = ModeCommand(sender_id="operator", seq=10**15, sent_time_s=0.0, command="estop")
        n_forged = 0
        for i in range(60):  # 3 s at 20 Hz, during the flight
            uav3.put(uav2_state, encode(forged_state(i)))
            uav3.put(keys.mode_key(swarm), encode(dataclasses.replace(estop, seq=10**15 + i)))
            n_forged += 2
            time.sleep(0.05)
        result["forged"] = n_forged
        time.sleep(0.5)  # anything admitted would have reached the probe by now
        token.undeclare()  # type: ignore[no-untyped-call]
        with watch.lock:
            result["forged_seen"] = [k for k, p in watch.samples if forged(k, p, swarm)]
            result["tokens"] = set(watch.tokens)
        result["stderr"] = finish(launcher)
        yield result
    finally:
        for session in sessions:
            session.close()  # type: ignore[no-untyped-call]
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()


def test_nobody_speaks_out_of_turn_in_a_secure_launch(attack_run: dict[str, Any]) -> None:
    out: Path = attack_run["out"]
    swarm = attack_run["swarm"]
    live = metrics(out)
    assert live["passed"] and live["collisions"] == 0, live
    assert attack_run["refused_connect"] == 2
    assert attack_run["forged_seen"] == []  # the probe saw genuine uav2 states, none of these
    assert f"swarmform/{swarm}/alive/uav2 SampleKind.PUT" in attack_run["tokens"]  # the real one
    # The launched recorder (a subscriber like every agent) got none of it either.
    recorded = list(iter_recording(out / "run.mcap"))
    uav2_states = [r.document for r in recorded if r.key == keys.state_key(swarm, "uav2")]
    assert uav2_states and not [d for d in uav2_states if d["eta"][3] == FORGED_TX_M]
    commands = [r.document["command"] for r in recorded if r.key == keys.mode_key(swarm)]
    assert "activate" in commands and "estop" not in commands
    # The router counted every refusal, and the launcher said so.
    report = json.loads((out / "security.json").read_text())
    assert report["mode"] == "mtls" and report["ephemeral_keys"]
    assert report["refused_messages"] >= attack_run["forged"], report
    assert report["refused_connections"] >= 2, report
    assert "the router refused" in attack_run["stderr"]


def test_a_secure_peer_mesh_flies_the_corridor(tmp_path: Path) -> None:
    config_path = swarm_config(tmp_path, f"secp{free_port()}")
    out = tmp_path / "run"
    stderr = finish(start_launch(config_path, out, "--peer"))
    live = metrics(out)
    assert live["passed"] and live["collisions"] == 0, live
    report = json.loads((out / "security.json").read_text())
    assert report["mode"] == "mtls" and len(report["logs"]) >= 5  # every peer enforces
    assert report["refused_messages"] == 0 and report["refused_connections"] == 0, report
    logs = (out / "logs" / "uav1.log").read_text()
    assert "tls/127.0.0.1" in logs and "tcp/127.0.0.1" not in logs
    assert "fresh keys for this run" in stderr


def test_a_non_member_flood_never_reaches_the_agents_decoders(tmp_path: Path) -> None:
    swarm = f"flood{free_port()}"
    config_path = swarm_config(tmp_path, swarm)
    out = tmp_path / "run"
    port = free_port()
    launcher = start_launch(
        config_path,
        out,
        "--insecure",
        "--no-operator",
        "--duration",
        "8",
        "--router-port",
        str(port),
    )
    try:
        log = out / "logs" / "uav1.log"
        assert wait_for(lambda: log.exists() and b"running at" in log.read_bytes(), 30.0)
        session = zenoh.open(client(f"tcp/127.0.0.1:{port}", 10000))
        valid = encode(dataclasses.replace(forged_state(0), sender_id="uav9"))
        key = keys.state_key(swarm, "uav9")
        sent = 0
        try:
            pub = session.declare_publisher(key)
            end_s = time.monotonic() + 3.0
            while time.monotonic() < end_s:  # ~5,000 states/s, with some garbage
                for _ in range(49):
                    pub.put(valid)
                pub.put(b"\xc1 not msgpack")
                sent += 50
                time.sleep(0.01)
        finally:
            session.close()  # type: ignore[no-untyped-call]
        finish(launcher)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    network = json.loads((out / "network.json").read_text())
    for agent in ("uav1", "uav2", "uav3", "uav4"):
        rejected = network["agents"][agent]["rejected"]
        # Every one dropped before decoding: none of the garbage was found `malformed`.
        assert rejected.get("non_member", 0) > sent // 4, (agent, rejected, sent)
        assert "malformed" not in rejected, (agent, rejected)
