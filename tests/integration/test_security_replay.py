"""`swarmform replay` on a secured router: it speaks as `replay`, admitted only when allowed.

A real `swarmform router --config --security mtls --key-dir` (with and without
`--allow-replay`) and a real `swarmform replay` subprocess republishing a small recording;
a session as `monitor` in this process says what reached the swarm, and the router's own
log (RUST_LOG = REFUSAL_LOG_FILTER) what it refused.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from swarmform.config import load_config
from swarmform.config.network import NetworkConfig
from swarmform.config.security import SecurityConfig
from swarmform.recording.mcap_io import Recorder
from swarmform.security import (
    REFUSAL_LOG_FILTER,
    Identity,
    RefusalCounter,
    Role,
    default_identities,
    init_keystore,
    session_config,
)
from swarmform.transport import keys
from swarmform.transport.codec import encode
from tests.builders import agent_state
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[2]
COUNT = 30


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarmform.apps.cli", *args]


def recording(path: Path, swarm: str) -> Path:
    """COUNT states of uav1, 20 ms apart."""
    recorder = Recorder(path, time.time_ns, time.monotonic() - time.time())
    for seq in range(COUNT):
        state = agent_state("uav1", seq)
        recorder.on_sample(keys.state_key(swarm, "uav1"), encode(state), None)
        time.sleep(0.02)
    recorder.close()
    return path


@pytest.mark.parametrize("allowed", [False, True], ids=["refused", "allow-replay"])
def test_replay_needs_the_routers_permission(tmp_path: Path, allowed: bool) -> None:
    swarm = f"rep{free_port()}"
    config_path = tmp_path / "swarm.toml"
    config_path.write_text(
        f'[swarm]\nname = "{swarm}"\n[[swarm.agents]]\nid = "uav1"\n[[swarm.agents]]\nid = "uav2"\n'
    )
    config = load_config(config_path)
    key_dir = init_keystore(tmp_path / "keys", swarm, default_identities(config.swarm)).path
    flags = ["--config", str(config_path), "--security", "mtls", "--key-dir", str(key_dir)]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_path = tmp_path / "router.log"
    router = subprocess.Popen(
        cli("router", "--listen", endpoint, *flags, *(["--allow-replay"] if allowed else [])),
        stdout=log_path.open("wb"),
        stderr=subprocess.STDOUT,
        env={**os.environ, "RUST_LOG": REFUSAL_LOG_FILTER},
        cwd=ROOT,
    )
    seen: list[str] = []
    lock = threading.Lock()
    probe: zenoh.Session | None = None
    try:
        deadline = time.monotonic() + 30.0
        while b"router ready" not in log_path.read_bytes():
            assert router.poll() is None and time.monotonic() < deadline, log_path.read_text()
            time.sleep(0.05)
        net = NetworkConfig(mode="client", connect=[endpoint])
        security = SecurityConfig(mode="mtls", key_dir=str(key_dir))
        probe = zenoh.open(
            session_config(net, security, Identity(Role.MONITOR), config.swarm, key_dir)
        )

        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                seen.append(str(sample.key_expr))

        probe.declare_subscriber(keys.swarm_space_key(swarm), on_sample)
        mcap = recording(tmp_path / "run.mcap", swarm)
        replay = subprocess.run(
            cli("replay", str(mcap), *flags, "--mode", "client", "--connect", endpoint),
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
        assert replay.returncode == 0, replay.stderr
        assert f"replayed {COUNT} messages" in replay.stdout
        time.sleep(0.5)  # what was admitted has reached the probe by now
    finally:
        if probe is not None:
            probe.close()  # type: ignore[no-untyped-call]
        router.terminate()
        router.wait(15)
    log = log_path.read_text(errors="replace")
    refusals = RefusalCounter().feed_all(log.splitlines())
    with lock:
        delivered = len(seen)
    unknown = "did not match any configured ACL subject" in log
    if allowed:
        # Best effort: the first few can precede the probe's routes on a fresh router.
        assert delivered >= COUNT // 2, delivered
        assert refusals.dropped == 0 and not unknown
    else:
        # `replay` is no subject of the access control: the router tells it of no subscriber
        # (so its puts never leave it) and drops what it declares.
        assert delivered == 0
        assert unknown and refusals.dropped >= 1, log[-2000:]
