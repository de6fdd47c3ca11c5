"""Bus over real Zenoh sessions on 127.0.0.1 (multicast scouting off, explicit ports), with a
real router subprocess, a hostile raw publisher, liveliness of killed/frozen processes, swarm
isolation and receive-side link emulation. Every wait polls a condition with a deadline."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Generic, TypeVar

import msgpack
import pytest
import zenoh

from swarmform.config.network import NetworkConfig, router_config, zenoh_config
from swarmform.runtime.clock import ManualClock
from swarmform.transport import keys
from swarmform.transport.bus import Bus, EmulatedLink
from swarmform.transport.codec import encode
from swarmform.transport.messages import (
    AgentState,
    ModeCommand,
    RateCommand,
    Telemetry,
)
from tests.builders import agent_state
from tests.builders import telemetry as build_telemetry
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

T = TypeVar("T")
REPO_ROOT = Path(__file__).resolve().parents[2]
LOCAL = "tcp/127.0.0.1:{port}"


def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.01) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passed; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def publish_until(
    publish: Callable[[int], None], predicate: Callable[[], bool], timeout_s: float = 5.0
) -> bool:
    """Publish repeatedly until ``predicate`` holds: best-effort samples sent before the
    subscriber's declaration has propagated are legitimately lost, so one-shot sends would race."""
    deadline = time.monotonic() + timeout_s
    i = 0
    while time.monotonic() < deadline:
        publish(i)
        i += 1
        if wait_for(predicate, 0.02, 0.005):
            return True
    return predicate()


class Collector(Generic[T]):
    """Thread-safe list for values delivered on Zenoh threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[T] = []

    def __call__(self, item: T) -> None:
        with self._lock:
            self._items.append(item)

    def items(self) -> list[T]:
        with self._lock:
            return list(self._items)

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


def state(sender: str, seq: int = 0, tx_m: float = 1.0) -> AgentState:
    return agent_state(
        sender,
        seq,
        sent_time_s=0.5 * seq,
        eta=(0.25, 1.0, 2.0, tx_m, -0.5),
        position_m=(3.0, -4.0),
        covariance_m2=(0.04, 0.0, 0.09),
        radius_m=0.35,
        mode="flying",
    )


@pytest.fixture
def buses() -> Iterator[Callable[..., Bus]]:
    """Factory of Buses, all closed at teardown."""
    opened: list[Bus] = []

    def make(net: NetworkConfig, swarm: str, node_id: str, **kwargs: object) -> Bus:
        bus = Bus(net, swarm=swarm, node_id=node_id, **kwargs)  # type: ignore[arg-type]
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.close()


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture
def router() -> Iterator[str]:
    """A real `swarmform router` subprocess on a free port; yields its endpoint."""
    port = free_port()
    endpoint = LOCAL.format(port=port)
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmform.apps.router", "--listen", endpoint],
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert wait_for(lambda: _port_open(port) or proc.poll() is not None, 30.0)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else b""
        yield endpoint
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0  # clean exit on SIGTERM is part of the contract
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def peer_pair(buses: Callable[..., Bus], swarm: str = "s1") -> tuple[Bus, Bus]:
    """Two peer-mode buses: a listens on a free loopback port, b dials it."""
    endpoint = LOCAL.format(port=free_port())
    a = buses(NetworkConfig(listen=[endpoint]), swarm, "a1")
    b = buses(NetworkConfig(listen=[], connect=[endpoint]), swarm, "b1")
    assert wait_for(lambda: a.connected_peer_count() >= 1 and b.connected_peer_count() >= 1, 5.0)
    return a, b


# ------------------------------------------------------------------------------ config


def test_zenoh_config_uses_explicit_loopback_endpoints_and_short_lease() -> None:
    net = NetworkConfig(connect=["tcp/127.0.0.1:7000"], liveliness_lease_s=1.0)
    cfg = zenoh_config(net, ["tcp/127.0.0.1:7001"])
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7001"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(cfg.get_json("transport/link/tx/keep_alive")) == 4
    assert json.loads(cfg.get_json("transport/shared_memory/enabled")) is False
    default_listen = zenoh_config(NetworkConfig()).get_json("listen/endpoints")
    assert json.loads(default_listen) == ["tcp/127.0.0.1:0"]  # never Zenoh's tcp/[::]:0
    client = zenoh_config(NetworkConfig(mode="client", connect=["tcp/127.0.0.1:7447"]))
    assert json.loads(client.get_json("listen/endpoints")) == []
    rcfg = router_config(NetworkConfig(), ["tcp/127.0.0.1:7002"])
    assert json.loads(rcfg.get_json("mode")) == "router"
    assert json.loads(rcfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7002"]
    with pytest.raises(ValueError, match="proto"):
        NetworkConfig(connect=["127.0.0.1:7447"])


def test_zenoh_json5_file_overrides_everything(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7111"] }, }\n')
    net = NetworkConfig(zenoh_config_file=str(path), connect=["tcp/127.0.0.1:1"])
    cfg = zenoh_config(net)
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7111"]
    assert json.loads(cfg.get_json("connect/endpoints")) == []
    per_agent = zenoh_config(net, ["tcp/127.0.0.1:7112"])
    assert json.loads(per_agent.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7112"]


# ------------------------------------------------------------------------------ peers


def test_two_peers_exchange_agent_state(buses: Callable[..., Bus]) -> None:
    a, b = peer_pair(buses)
    at_a: Collector[AgentState] = Collector()
    at_b: Collector[AgentState] = Collector()
    a.subscribe_states(at_a)
    b.subscribe_states(at_b)

    def both(i: int) -> None:
        a.publish(state("a1", i))
        b.publish(state("b1", i, tx_m=-7.0))

    assert publish_until(both, lambda: len(at_a) > 0 and len(at_b) > 0)
    got = at_b.items()[0]
    assert got == state("a1", got.seq)  # every field survived, exactly
    assert all(m.sender_id == "a1" for m in at_b.items())  # own samples are not looped back
    assert a.own_samples == 0 and b.own_samples == 0  # … not even into the callbacks
    assert all(m.sender_id == "b1" and m.eta[3] == -7.0 for m in at_a.items())
    assert a.rejections.total() == 0 and b.rejections.total() == 0
    with pytest.raises(ValueError, match="sender_id"):
        a.publish(state("b1"))  # a bus only speaks for its own node


def test_close_is_idempotent(buses: Callable[..., Bus]) -> None:
    a, _ = peer_pair(buses)
    a.subscribe_states(lambda _m: None)
    a.declare_liveliness("a1")
    a.publish(state("a1"))
    a.close()
    a.close()
    assert a.closed
    with pytest.raises(RuntimeError, match="closed"):
        a.publish(state("a1"))


# ------------------------------------------------------------------------------ router


def test_clients_through_router_subprocess(router: str, buses: Callable[..., Bus]) -> None:
    net = NetworkConfig(mode="client", connect=[router])
    agent = buses(net, "s1", "a1")
    operator = buses(net, "s1", "operator")
    monitor = buses(net, "s1", "monitor")
    states: Collector[AgentState] = Collector()
    telemetry: Collector[Telemetry] = Collector()
    rates: Collector[RateCommand] = Collector()
    modes: Collector[ModeCommand] = Collector()
    raw: Collector[tuple[str, bytes, float | None]] = Collector()
    agent.subscribe_operator(rates, modes)
    monitor.subscribe_states(states)
    monitor.subscribe_telemetry(telemetry)
    monitor.subscribe_all(lambda k, p, t: raw((k, p, t)))
    tele = build_telemetry(
        "a1", sent_time_s=1.0, mode="flying", armed=True, airborne=True, tick=10,
        tick_jitter_p99_s=0.001,
    )

    def send(i: int) -> None:
        agent.publish(state("a1", i))
        agent.publish(tele)
        operator.publish(
            RateCommand(
                sender_id="operator",
                seq=i,
                sent_time_s=0.0,
                eta_rate=(0.0, 0.0, 0.0, 0.1, 0.0),
                deadman=True,
            )
        )
        operator.publish(ModeCommand(sender_id="operator", seq=i, sent_time_s=0.0, command="hold"))

    assert publish_until(
        send, lambda: min(len(states), len(telemetry), len(rates), len(modes), len(raw)) > 0
    )
    assert states.items()[0].sender_id == "a1"
    assert telemetry.items()[0] == tele
    assert rates.items()[0].eta_rate == (0.0, 0.0, 0.0, 0.1, 0.0)
    assert modes.items()[0].command == "hold"
    key, payload, zenoh_time_s = raw.items()[0]
    assert keys.parse_key(key) is not None and payload
    assert zenoh_time_s is not None and zenoh_time_s > 1.6e9  # HLC timestamp, Unix seconds


def test_two_swarms_on_one_router_are_isolated(router: str, buses: Callable[..., Bus]) -> None:
    net = NetworkConfig(mode="client", connect=[router])
    # Same agent ids in both swarms: only the key's swarm chunk can keep them apart.
    alpha_pub, alpha_sub = buses(net, "alpha", "a1"), buses(net, "alpha", "a2")
    beta_pub, beta_sub = buses(net, "beta", "a1"), buses(net, "beta", "a2")
    alpha_states: Collector[AgentState] = Collector()
    beta_states: Collector[AgentState] = Collector()
    alpha_raw: Collector[str] = Collector()
    beta_raw: Collector[str] = Collector()
    alpha_sub.subscribe_states(alpha_states)
    beta_sub.subscribe_states(beta_states)
    alpha_sub.subscribe_all(lambda k, _p, _t: alpha_raw(k))
    beta_sub.subscribe_all(lambda k, _p, _t: beta_raw(k))
    alpha_alive: Collector[str] = Collector()
    alpha_sub.subscribe_liveliness(lambda agent, _alive: alpha_alive(agent))
    beta_pub.declare_liveliness("b-only")
    alpha_pub.declare_liveliness("a1")

    # Publish interleaved until each side has seen plenty of its own swarm: any cross-talk
    # published in between would have had every chance to arrive.
    def both(i: int) -> None:
        alpha_pub.publish(state("a1", i, tx_m=1.0))
        beta_pub.publish(state("a1", i, tx_m=2.0))

    assert publish_until(
        both,
        lambda: len(alpha_states) >= 20 and len(beta_states) >= 20 and len(alpha_alive) >= 1,
    )
    assert {m.eta[3] for m in alpha_states.items()} == {1.0}
    assert {m.eta[3] for m in beta_states.items()} == {2.0}
    assert all(k.startswith("swarmform/alpha/") for k in alpha_raw.items())
    assert all(k.startswith("swarmform/beta/") for k in beta_raw.items())
    assert "b-only" not in alpha_alive.items()


def test_router_reads_network_table_and_stops_on_sigint(tmp_path: Path) -> None:
    port = free_port()
    config = tmp_path / "swarm.toml"
    config.write_text(f'[network]\nrouter_listen = ["tcp/127.0.0.1:{port}"]\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmform.apps.router", "--config", str(config)],
        cwd=REPO_ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_for(lambda: _port_open(port) or proc.poll() is not None, 15.0)
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_router_fails_cleanly_on_a_busy_port() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = LOCAL.format(port=busy.getsockname()[1])
        result = subprocess.run(
            [sys.executable, "-m", "swarmform.apps.router", "--listen", endpoint],
            cwd=REPO_ROOT,
            capture_output=True,
            timeout=30,
        )
    assert result.returncode == 1
    assert b"cannot start" in result.stderr


# ------------------------------------------------------------------------------ hostile


def test_hostile_publisher_is_counted_and_harmless(buses: Callable[..., Bus]) -> None:
    endpoint = LOCAL.format(port=free_port())
    victim = buses(NetworkConfig(listen=[endpoint]), "s1", "v1")
    friend = buses(NetworkConfig(listen=[], connect=[endpoint]), "s1", "a1")
    hostile = zenoh.open(zenoh_config(NetworkConfig(listen=[], connect=[endpoint])))
    try:
        got: Collector[AgentState] = Collector()
        victim.subscribe_states(got)

        def bomb(_m: AgentState) -> None:
            raise RuntimeError("callback bug")

        victim.subscribe_states(bomb)  # a raising callback must not break delivery

        good = msgpack.unpackb(encode(state("a9")))
        nan_eta = {**good, "eta": [0.0, math.nan, 1.0, 0.0, 0.0]}
        wrong_version = {**good, "schema": 99}
        attacks = [
            (keys.state_key("s1", "a9"), os.urandom(200)),
            (keys.state_key("s1", "a9"), msgpack.packb(nan_eta)),
            (keys.state_key("s1", "a9"), msgpack.packb(wrong_version)),
            (keys.state_key("s1", "a9"), encode(state("a1"))),  # spoofs a1 from a9's key
            (keys.state_key("s1", "a9"), b"\x00" * 1_000_000),
            ("swarmform/s1/agent/a9/state", b"\xc1"),
        ]

        def publish(i: int) -> None:
            for key, payload in attacks:
                hostile.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            friend.publish(state("a1", i))

        expected = {"malformed", "non_finite", "wrong_schema", "sender_mismatch", "oversized"}
        assert publish_until(
            publish,
            lambda: expected <= set(victim.rejections.snapshot()) and len(got) > 0,
            timeout_s=10.0,
        ), victim.rejections.snapshot()
        assert all(m.sender_id == "a1" and m == state("a1", m.seq) for m in got.items())
        assert victim.callback_errors.get("state") >= 1
    finally:
        hostile.close()  # type: ignore[no-untyped-call]


# ------------------------------------------------------------------------------ liveliness

CHILD = """
import sys, time
from swarmform.config.network import NetworkConfig
from swarmform.transport.bus import Bus
bus = Bus(NetworkConfig(listen=[], connect=[sys.argv[1]]), swarm="lv", node_id=sys.argv[2])
bus.declare_liveliness(sys.argv[2])
print("ready", flush=True)
while True:
    time.sleep(1.0)
"""


@pytest.mark.parametrize(
    ("sig", "limit_s"),
    [(signal.SIGKILL, 1.5), (signal.SIGSTOP, 2.5)],  # killed: TCP reset; frozen: 1 s lease
    ids=["killed", "frozen"],
)
def test_liveliness_follows_process(
    buses: Callable[..., Bus], sig: signal.Signals, limit_s: float
) -> None:
    endpoint = LOCAL.format(port=free_port())
    observer = buses(NetworkConfig(listen=[endpoint]), "lv", "obs")
    alive: dict[str, bool] = {}
    lock = threading.Lock()

    def on_change(agent_id: str, is_alive: bool) -> None:
        with lock:
            alive[agent_id] = is_alive

    def state_of(agent_id: str) -> bool | None:
        with lock:
            return alive.get(agent_id)

    early = buses(NetworkConfig(listen=[], connect=[endpoint]), "lv", "early")
    early.declare_liveliness("early")
    assert wait_for(lambda: observer.connected_peer_count() >= 1, 5.0)
    observer.subscribe_liveliness(on_change)
    assert wait_for(lambda: state_of("early") is True, 5.0)  # history=True: already alive

    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, endpoint, "child"],
        cwd=REPO_ROOT,
        stdout=subprocess.DEVNULL,
    )
    try:
        assert wait_for(lambda: state_of("child") is True, 15.0)
        t0 = time.monotonic()
        os.kill(child.pid, sig)
        assert wait_for(lambda: state_of("child") is False, limit_s + 1.0)
        elapsed_s = time.monotonic() - t0
        assert elapsed_s < limit_s, elapsed_s
        assert state_of("early") is True
    finally:
        child.kill()
        child.wait()


# ------------------------------------------------------------------------------ link emulation


class FixedDelayLink:
    """A deterministic EmulatedLink: every payload is delivered exactly ``delay_s`` later."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self._lock = threading.Lock()
        self._queue: list[tuple[float, bytes]] = []
        self.offered = 0

    def offer(self, payload: bytes, now_s: float) -> None:
        with self._lock:
            self._queue.append((now_s + self.delay_s, payload))
            self.offered += 1

    def pop_due(self, now_s: float) -> list[bytes]:
        with self._lock:
            due = [p for t, p in self._queue if t <= now_s]
            self._queue = [(t, p) for t, p in self._queue if t > now_s]
            return due


def test_link_emulation_delays_until_pump(buses: Callable[..., Bus]) -> None:
    endpoint = LOCAL.format(port=free_port())
    clock = ManualClock(100.0)
    links: dict[tuple[str, str], FixedDelayLink] = {}

    def hook(src: str, dst: str) -> EmulatedLink:
        return links.setdefault((src, dst), FixedDelayLink(0.25))

    # operator and receiver only dial the sender; they find each other by gossip, which works
    # because each listens on an ephemeral loopback port (the NetworkConfig default) that
    # gossip can advertise. Peers do not relay for each other: with listen=[] they never meet.
    sender = buses(NetworkConfig(listen=[endpoint]), "s1", "a1")
    operator = buses(NetworkConfig(connect=[endpoint]), "s1", "operator")
    receiver = buses(
        NetworkConfig(connect=[endpoint]),
        "s1",
        "r1",
        link_emulation=hook,
        clock=clock,
    )
    got: Collector[AgentState] = Collector()
    also: Collector[AgentState] = Collector()
    modes: Collector[ModeCommand] = Collector()
    receiver.subscribe_states(got)
    receiver.subscribe_states(also)  # a second callback must not offer samples twice
    receiver.subscribe_operator(lambda _r: None, modes)
    assert wait_for(lambda: receiver.connected_peer_count() >= 2, 5.0)

    assert publish_until(
        lambda i: sender.publish(state("a1", i)),
        lambda: ("a1", "r1") in links and links[("a1", "r1")].offered > 0,
    )
    operator.publish(ModeCommand(sender_id="operator", seq=0, sent_time_s=0.0, command="land"))
    assert wait_for(lambda: ("operator", "r1") in links, 5.0)
    assert len(got) == 0 and len(modes) == 0  # queued on the link, not delivered
    assert receiver.pump(clock.now_s() + 0.2) == 0  # not due yet
    assert len(got) == 0
    delivered = receiver.pump(clock.now_s() + 0.25)
    assert delivered >= 2 and len(got) >= 1 and len(modes) == 1
    assert got.items()[0] == state("a1", got.items()[0].seq)
    seqs = [m.seq for m in got.items()]
    assert len(set(seqs)) == len(seqs) and [m.seq for m in also.items()] == seqs
    assert modes.items()[0].command == "land"
    assert receiver.rejections.total() == 0
