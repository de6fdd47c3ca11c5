"""Only members speak, through a real `swarmform router` subprocess with the generated config.

The router runs `python -m swarmform.apps.router --zenoh-config FILE` on a file written by
`write_zenoh_config(router_session_config(...))`, with RUST_LOG set so that it logs each
refusal (`swarmform.security.refusals`); the clients are real Zenoh sessions in this process,
each speaking as one member. Every wait polls a condition with a deadline; a message counts
as "never delivered" only once the router has logged dropping it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import pytest
import zenoh

from swarmform.config import SwarmConfig, load_config_text
from swarmform.config.network import NetworkConfig, zenoh_config
from swarmform.config.security import SecurityConfig
from swarmform.security import (
    DETAIL_LOG_FILTER,
    Identity,
    KeyStore,
    RefusalCounter,
    Role,
    default_identities,
    init_keystore,
    router_session_config,
    session_config,
    write_zenoh_config,
)
from swarmform.transport import keys
from tests.conftest import free_port
from tests.integration.swarm_helpers import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

REPO_ROOT = Path(__file__).resolve().parents[2]
SWARM: SwarmConfig = load_config_text(
    '[swarm]\nname = "sec"\n' + "".join(f'[[swarm.agents]]\nid = "uav{i}"\n' for i in (1, 2, 3))
).swarm
UAV2, UAV3 = Identity.agent("uav2"), Identity.agent("uav3")
OPERATOR, MONITOR = Identity(Role.OPERATOR), Identity(Role.MONITOR)


def publish_until(publish: Callable[[], None], predicate: Callable[[], bool]) -> bool:
    """Repeat ``publish`` until ``predicate``: a first sample can precede the routes."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        publish()
        if wait_for(predicate, 0.05):
            return True
    return False


@dataclass
class Node:
    """A Zenoh process whose output lines are kept and fed to a RefusalCounter."""

    proc: subprocess.Popen[str]
    refusals: RefusalCounter = field(default_factory=RefusalCounter)
    lines: list[str] = field(default_factory=list)
    _threads: list[threading.Thread] = field(default_factory=list)

    def __post_init__(self) -> None:
        # Zenoh's Rust logger writes to the process's *stdout*, mixed with its own output.
        for stream in (self.proc.stdout, self.proc.stderr):
            assert stream is not None
            thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
            thread.start()
            self._threads.append(thread)

    def _pump(self, stream: IO[str]) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))
            self.refusals.feed(line)

    def stop(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        for thread in self._threads:
            thread.join(5)


def start_node(argv: list[str]) -> Node:
    env = {**os.environ, "RUST_LOG": DETAIL_LOG_FILTER, "PYTHONPATH": str(REPO_ROOT)}
    proc = subprocess.Popen(
        [sys.executable, *argv],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO_ROOT,
    )
    return Node(proc)


def start_router(security: SecurityConfig, store: KeyStore, port: int, tmp: Path) -> Node:
    net = NetworkConfig(router_listen=[f"tcp/127.0.0.1:{port}"])
    cfg = router_session_config(net, security, SWARM, store.path)
    file = write_zenoh_config(cfg, tmp / f"router-{security.mode}.json5")
    node = start_node(["-m", "swarmform.apps.cli", "router", "--zenoh-config", str(file)])
    ready = wait_for(lambda: any("router ready" in x for x in node.lines), 30.0)
    assert ready, f"router did not start: {node.proc.poll()}"
    return node


class Inbox:
    """What a subscriber session received: (kind, key, payload) and liveliness tokens seen."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self.samples: list[tuple[str, str, bytes]] = []
        self.tokens: set[str] = set()
        space = keys.swarm_space_key(SWARM.name)
        self._subs = [
            session.declare_subscriber(space, self._on_sample),
            session.liveliness().declare_subscriber(
                keys.all_alive_key(SWARM.name), self._on_token, history=True
            ),
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append((str(sample.kind), str(sample.key_expr), sample.payload.to_bytes()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.tokens.add(str(sample.key_expr))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, _, p in self.samples]

    def has(self, payload: bytes) -> bool:
        return payload in self.payloads()


@dataclass
class Swarm:
    keys: KeyStore
    old_keys: Path  # the key set before `keys init --force`
    outsider: KeyStore  # another CA, same names
    tmp: Path


@pytest.fixture(scope="module")
def swarm_keys(tmp_path_factory: pytest.TempPathFactory) -> Swarm:
    tmp = tmp_path_factory.mktemp("security")
    init_keystore(tmp / "keys", SWARM.name, default_identities(SWARM))
    shutil.copytree(tmp / "keys", tmp / "old")
    current = init_keystore(tmp / "keys", SWARM.name, default_identities(SWARM), force=True)
    outsider = init_keystore(tmp / "outsider", SWARM.name, default_identities(SWARM))
    return Swarm(current, tmp / "old", outsider, tmp)


def client_net(port: int, scheme: str = "tcp") -> NetworkConfig:
    return NetworkConfig(
        mode="client", connect=[f"{scheme}/127.0.0.1:{port}"], connect_timeout_s=1.0
    )


@pytest.fixture(scope="module")
def mtls_router(swarm_keys: Swarm) -> Iterator[tuple[Node, int]]:
    port = free_port()
    security = SecurityConfig(mode="mtls", key_dir=str(swarm_keys.keys.path))
    node = start_router(security, swarm_keys.keys, port, swarm_keys.tmp)
    yield node, port
    node.stop()


def open_as(
    identity: Identity, security: SecurityConfig, store: KeyStore, port: int
) -> zenoh.Session:
    return zenoh.open(session_config(client_net(port), security, identity, SWARM, store.path))


def test_router_delivers_members_and_drops_every_forgery(
    swarm_keys: Swarm, mtls_router: tuple[Node, int]
) -> None:
    router, port = mtls_router
    security = SecurityConfig(mode="mtls", key_dir=str(swarm_keys.keys.path))
    store = swarm_keys.keys
    members = (MONITOR, UAV3, OPERATOR, MONITOR, Identity(Role.REPLAY))
    sessions = [open_as(i, security, store, port) for i in members]
    monitor, uav3, operator, monitor2, replay = sessions
    try:
        inbox = Inbox(monitor)
        own_state = keys.state_key(SWARM.name, "uav3")
        assert publish_until(
            lambda: uav3.put(own_state, b"uav3-hello"), lambda: inbox.has(b"uav3-hello")
        )
        before = router.refusals.dropped
        # uav3 forges uav2's state, an operator command, a delete and uav2's liveliness,
        # then speaks for itself on the same link (so after the forgeries, in order).
        uav3.put(keys.state_key(SWARM.name, "uav2"), b"FORGED-state")
        uav3.put(keys.mode_key(SWARM.name), b"FORGED-mode")
        uav3.delete(keys.state_key(SWARM.name, "uav2"))
        forged_token = uav3.liveliness().declare_token(keys.alive_key(SWARM.name, "uav2"))
        own_token = uav3.liveliness().declare_token(keys.alive_key(SWARM.name, "uav3"))
        queryable = uav3.declare_queryable(own_state, lambda query: None)  # unused: denied
        uav3.put(own_state, b"uav3-after")
        monitor2.put(keys.state_key(SWARM.name, "uav1"), b"FORGED-by-monitor")
        # replay has a valid certificate, but allow_replay is off: it matches no ACL subject.
        replay.put(keys.state_key(SWARM.name, "uav1"), b"FORGED-by-replay")
        mode = keys.mode_key(SWARM.name)
        assert publish_until(
            lambda: operator.put(mode, b"operator-hold"), lambda: inbox.has(b"operator-hold")
        )
        assert wait_for(lambda: inbox.has(b"uav3-after"))
        assert wait_for(lambda: keys.alive_key(SWARM.name, "uav3") in inbox.tokens)
        assert wait_for(lambda: router.refusals.dropped >= before + 7), router.refusals.drops
        drops = router.refusals.drops[before:]
        assert not any(p.startswith(b"FORGED") for p in inbox.payloads())
        assert not any(kind == "SampleKind.DELETE" for kind, _, _ in inbox.samples)
        assert keys.alive_key(SWARM.name, "uav2") not in inbox.tokens
        by_key = {(d.subject, d.action, d.key) for d in drops}
        # Zenoh logs no detail for a remote that matches no subject: default deny, silently.
        assert (None, None, None) in by_key
        for expected in (
            ("agent.uav3", "Put", keys.state_key(SWARM.name, "uav2")),
            ("agent.uav3", "Put", keys.mode_key(SWARM.name)),
            ("agent.uav3", "Delete", keys.state_key(SWARM.name, "uav2")),
            ("agent.uav3", "Liveliness Token", keys.alive_key(SWARM.name, "uav2")),
            ("agent.uav3", "Declare Queryable", own_state),
            ("monitor", "Put", keys.state_key(SWARM.name, "uav1")),
        ):
            assert expected in by_key, (expected, by_key)
        queryable.undeclare()
        forged_token.undeclare()
        own_token.undeclare()
    finally:
        for s in sessions:
            s.close()  # type: ignore[no-untyped-call]


def test_outsiders_cannot_connect_and_the_router_says_why(
    swarm_keys: Swarm, mtls_router: tuple[Node, int]
) -> None:
    router, port = mtls_router
    store = swarm_keys.keys
    security = SecurityConfig(mode="mtls", key_dir=str(store.path))
    ca = json.dumps(str(store.ca_certificate))

    def no_certificate() -> zenoh.Config:
        cfg = zenoh_config(client_net(port), tls=True)
        cfg.insert_json5("transport/link/tls/root_ca_certificate", ca)
        return cfg

    def other_ca(path: Path) -> zenoh.Config:
        # Trusts the swarm's CA (so the router's certificate passes) but presents a
        # certificate the swarm's CA never issued: another CA's, or the pre-rotation one.
        cfg = session_config(client_net(port), security, UAV2, SWARM, path)
        cfg.insert_json5("transport/link/tls/root_ca_certificate", ca)
        return cfg

    attempts: dict[str, Callable[[], zenoh.Config]] = {
        "no certificate": no_certificate,
        "another CA": lambda: other_ca(swarm_keys.outsider.path),
        "rotated-away key set": lambda: other_ca(swarm_keys.old_keys),
        "old key set, old CA": lambda: session_config(
            client_net(port), security, UAV2, SWARM, swarm_keys.old_keys
        ),
        "plain tcp": lambda: zenoh_config(client_net(port)),
    }
    before = router.refusals.refused_links

    def try_open(make: Callable[[], zenoh.Config]) -> str:
        try:
            session = zenoh.open(make())
        except zenoh.ZError:
            return "refused"
        session.close()  # type: ignore[no-untyped-call]
        return "CONNECTED"

    with ThreadPoolExecutor(len(attempts)) as pool:
        results = dict(zip(attempts, pool.map(try_open, attempts.values()), strict=True))
    assert results == dict.fromkeys(attempts, "refused")
    assert try_open(
        lambda: session_config(client_net(port), security, UAV2, SWARM, store.path)
    ) == ("CONNECTED")
    # Four handshakes reach the router's certificate check (the old CA one fails at the
    # client, which does not trust the new router certificate).
    assert wait_for(lambda: router.refusals.refused_links >= before + 4), router.refusals.handshakes
    assert router.refusals.handshakes["invalid peer certificate: UnknownIssuer"] >= 2
    assert router.refusals.handshakes["peer sent no certificates"] >= 1
    assert router.refusals.handshakes["received corrupt message of type InvalidContentType"] >= 1


def test_usrpwd_router_refuses_bad_logins_and_forgeries(swarm_keys: Swarm) -> None:
    store = swarm_keys.keys
    security = SecurityConfig(mode="usrpwd", key_dir=str(store.path))
    port = free_port()
    router = start_router(security, store, port, swarm_keys.tmp)
    sessions: list[zenoh.Session] = []
    try:

        def login(user: str | None, password: str | None) -> zenoh.Config:
            cfg = zenoh_config(client_net(port))
            if user is not None:
                cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
                cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
            return cfg

        bad = [login("agent.uav3", "wrong"), login(None, None), login("intruder", "x")]
        with ThreadPoolExecutor(len(bad)) as pool:
            outcomes = list(pool.map(_opens, bad))
        assert outcomes == [False, False, False]
        assert wait_for(lambda: router.refusals.refused_links >= 3), router.refusals.logins
        assert set(router.refusals.logins) == {
            "Invalid password",
            "Expected extension",
            "Invalid user",
        }

        monitor, uav3 = (open_as(i, security, store, port) for i in (MONITOR, UAV3))
        sessions += [monitor, uav3]
        inbox = Inbox(monitor)
        own = keys.state_key(SWARM.name, "uav3")
        assert publish_until(lambda: uav3.put(own, b"uav3-hello"), lambda: inbox.has(b"uav3-hello"))
        before = router.refusals.dropped
        uav3.put(keys.state_key(SWARM.name, "uav2"), b"FORGED-state")
        uav3.put(own, b"uav3-after")
        assert wait_for(lambda: inbox.has(b"uav3-after"))
        assert wait_for(lambda: router.refusals.dropped > before)
        assert not inbox.has(b"FORGED-state")
        drop = router.refusals.drops[before]
        assert (drop.subject, drop.key) == ("agent.uav3", keys.state_key(SWARM.name, "uav2"))
    finally:
        for s in sessions:
            s.close()  # type: ignore[no-untyped-call]
        router.stop()


def _opens(cfg: zenoh.Config) -> bool:
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError:
        return False
    session.close()  # type: ignore[no-untyped-call]
    return True
