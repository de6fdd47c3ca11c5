"""Receive-side hygiene over real Zenoh: only the swarm's members reach a bus's decoder.

A bus given the config's member ids drops every state, telemetry and liveliness token of
another id before decoding, counted as `non_member`; nothing reaches its callbacks, its
link emulation or its liveliness table. A non-member's garbage counted as `non_member` (never
as `malformed`) is the proof that it was not decoded. Real peer sessions on 127.0.0.1.
"""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from swarmform.config.network import NetworkConfig, zenoh_config
from swarmform.runtime.clock import ManualClock
from swarmform.transport import keys
from swarmform.transport.bus import Bus, EmulatedLink
from swarmform.transport.codec import encode
from swarmform.transport.messages import AgentState
from tests.builders import agent_state as state
from tests.conftest import free_port
from tests.integration.swarm_helpers import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

SWARM = "hyg"
MEMBERS = ("uav1", "uav2")


class Links:
    """Link emulation that delivers at once, and remembers which sources it was asked for."""

    def __init__(self) -> None:
        self.sources: list[str] = []

    def __call__(self, src: str, dst: str) -> EmulatedLink:
        self.sources.append(src)
        return _Passthrough()


class _Passthrough:
    def __init__(self) -> None:
        self._queue: list[bytes] = []

    def offer(self, payload: bytes, now_s: float) -> None:
        self._queue.append(payload)

    def pop_due(self, now_s: float) -> list[bytes]:
        due, self._queue = self._queue, []
        return due


def test_a_non_members_samples_and_tokens_never_reach_the_decoder() -> None:
    endpoint, recorder_endpoint = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    both = [endpoint, recorder_endpoint]  # peers do not relay: everyone dials both
    links = Links()
    victim = Bus(
        NetworkConfig(listen=[endpoint]),
        swarm=SWARM,
        node_id="uav1",
        members=MEMBERS,
        link_emulation=links,
        clock=ManualClock(),
    )
    member = Bus(NetworkConfig(listen=[], connect=both), swarm=SWARM, node_id="uav2")
    outsider = zenoh.open(zenoh_config(NetworkConfig(listen=[], connect=both)))
    lock = threading.Lock()
    states: list[str] = []
    tokens: list[str] = []
    raw: list[str] = []
    recorder = Bus(
        NetworkConfig(listen=[recorder_endpoint]), swarm=SWARM, node_id="rec", members=MEMBERS
    )
    try:

        def on_state(msg: AgentState) -> None:
            with lock:
                states.append(msg.sender_id)

        def on_token(agent_id: str, alive: bool) -> None:
            with lock:
                tokens.append(agent_id)

        victim.subscribe_states(on_state)
        victim.subscribe_liveliness(on_token)
        recorder.subscribe_all(lambda key, payload, t: raw.append(key))
        intruder_token = outsider.liveliness().declare_token(keys.alive_key(SWARM, "uav9"))
        member.declare_liveliness("uav2")
        sent = 0
        deadline = time.monotonic() + 10.0
        # Until the member's states arrive, with the outsider's interleaved: valid states
        # from a non-member id, garbage on its key, a spoofed member state on its key.
        while time.monotonic() < deadline:
            for _ in range(20):
                outsider.put(keys.state_key(SWARM, "uav9"), encode(state("uav9", sent)))
                outsider.put(keys.state_key(SWARM, "uav9"), b"\xc1 not msgpack")
                outsider.put(keys.state_key(SWARM, "uav9"), encode(state("uav2", sent)))
                outsider.put(keys.telemetry_key(SWARM, "uav9"), b"\xc1")
                sent += 4
            member.publish(state("uav2", sent))
            victim.pump(0.0)
            with lock:
                if "uav2" in states and "uav2" in tokens and raw:
                    break
            time.sleep(0.02)
        victim.pump(0.0)
        assert wait_for(lambda: victim.rejections.get("non_member") >= 60), (
            victim.rejections.snapshot()
        )
        with lock:
            assert set(states) == {"uav2"} and "uav2" in tokens
            assert "uav9" not in tokens  # the liveliness table holds members only
        assert wait_for(lambda: "swarmform/hyg/agent/uav2/state" in raw)
        assert not any("uav9" in key for key in raw)  # recorders keep members only
        assert recorder.rejections.get("non_member") > 0
        snapshot = victim.rejections.snapshot()
        # Never decoded: the garbage is not `malformed`, the spoof not `sender_mismatch`.
        assert set(snapshot) == {"non_member"}, snapshot
        assert links.sources == ["uav2"]  # no emulated link was ever made for the outsider
        intruder_token.undeclare()  # type: ignore[no-untyped-call]
    finally:
        outsider.close()  # type: ignore[no-untyped-call]
        for bus in (recorder, member, victim):
            bus.close()


def test_a_bus_without_members_still_decodes_everyone() -> None:
    """No member list (a tool that watches any swarm): today's behaviour, every id decoded."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    open_bus = Bus(NetworkConfig(listen=[endpoint]), swarm=SWARM, node_id="probe")
    outsider = Bus(NetworkConfig(listen=[], connect=[endpoint]), swarm=SWARM, node_id="uav9")
    got: list[str] = []
    try:
        open_bus.subscribe_states(lambda m: got.append(m.sender_id))
        deadline = time.monotonic() + 10.0
        seq = 0
        while not got and time.monotonic() < deadline:
            outsider.publish(state("uav9", seq))
            seq += 1
            time.sleep(0.02)
        assert got and got[0] == "uav9"
        assert open_bus.rejections.get("non_member") == 0
    finally:
        outsider.close()
        open_bus.close()
