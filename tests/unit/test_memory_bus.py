"""transport.memory: the in-memory bus carries exactly what the wire carries, when flushed."""

from __future__ import annotations

import dataclasses
import inspect
import math

import pytest

from swarmform.netem import NetemProfile, NetworkEmulator
from swarmform.runtime.clock import ManualClock
from swarmform.transport.bus import Bus
from swarmform.transport.memory import MemoryNetwork
from swarmform.transport.messages import AgentState, ModeCommand, RateCommand, Telemetry
from tests.builders import agent_state
from tests.builders import telemetry as build_telemetry

GOOD = agent_state("a", 1)


def network() -> tuple[ManualClock, MemoryNetwork]:
    clock = ManualClock()
    return clock, MemoryNetwork("t", clock)


def test_it_has_the_bus_methods_nodes_and_consoles_use() -> None:
    _, net = network()
    memory = net.bus("a")
    for name in (
        "publish",
        "subscribe_states",
        "subscribe_operator",
        "subscribe_liveliness",
        "subscribe_telemetry",
        "declare_liveliness",
        "pump",
        "close",
    ):
        ours = inspect.signature(getattr(memory, name)).parameters
        theirs = inspect.signature(getattr(Bus, name)).parameters
        assert list(ours) == [p for p in theirs if p != "self"], name
    assert memory.rejections.snapshot() == {}


def test_nothing_arrives_before_a_flush_and_own_messages_never_come_back() -> None:
    _, net = network()
    a, b = net.bus("a"), net.bus("b")
    got_a: list[AgentState] = []
    got_b: list[AgentState] = []
    a.subscribe_states(got_a.append)
    b.subscribe_states(got_b.append)
    a.publish(GOOD)
    assert got_b == []
    assert net.flush() == 1
    assert got_b == [GOOD] and got_a == []
    assert got_b[0] is not GOOD  # decoded from the bytes, not handed over
    assert b.state_stats.offered == b.state_stats.decoded == 1


def test_the_strict_decoder_rejects_what_a_wire_would_reject() -> None:
    _, net = network()
    a, b = net.bus("a"), net.bus("b")
    got: list[AgentState] = []
    b.subscribe_states(got.append)
    a.publish(dataclasses.replace(GOOD, eta=(math.nan, 1.0, 1.0, 0.0, 0.0)))
    a.publish(dataclasses.replace(GOOD, covariance_m2=(0.01, 0.5, 0.01)))  # not SPD
    net.flush()
    assert got == []
    assert b.rejections.snapshot() == {"non_finite": 1, "bad_covariance": 1}


def test_publishing_checks_the_sender_and_the_bus() -> None:
    _, net = network()
    a = net.bus("a")
    with pytest.raises(ValueError, match="not this node"):
        a.publish(dataclasses.replace(GOOD, sender_id="b"))
    with pytest.raises(ValueError, match="already has a bus"):
        net.bus("a")
    a.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.publish(GOOD)


def test_operator_and_telemetry_kinds_reach_only_their_subscribers() -> None:
    _, net = network()
    operator, agent, monitor = net.bus("operator"), net.bus("a"), net.bus("monitor")
    rates: list[RateCommand] = []
    modes: list[ModeCommand] = []
    telemetry: list[Telemetry] = []
    agent.subscribe_operator(rates.append, modes.append)
    monitor.subscribe_telemetry(telemetry.append)
    operator.publish(
        RateCommand(sender_id="operator", seq=1, sent_time_s=0.0, eta_rate=(0.0,) * 5, deadman=True)
    )
    operator.publish(ModeCommand(sender_id="operator", seq=2, sent_time_s=0.0, command="land"))
    agent.publish(build_telemetry("a", 1))
    net.flush()
    assert [r.seq for r in rates] == [1] and [m.command for m in modes] == ["land"]
    assert [t.sender_id for t in telemetry] == ["a"]


def test_liveliness_appears_with_history_and_vanishes_on_close() -> None:
    _, net = network()
    a, b = net.bus("a"), net.bus("b")
    seen: list[tuple[str, bool]] = []
    a.declare_liveliness("a")
    net.flush()
    b.subscribe_liveliness(lambda agent_id, alive: seen.append((agent_id, alive)))
    assert seen == []
    net.flush()
    assert seen == [("a", True)]  # already alive: reported on subscription (history)
    a.close()
    net.flush()
    assert seen == [("a", True), ("a", False)]


def test_link_emulation_delays_until_pumped_at_the_due_time() -> None:
    clock, net = network()
    emulator = NetworkEmulator(NetemProfile.uniform("delay 250ms"), 1)
    a = net.bus("a")
    b = net.bus("b", link_emulation=emulator.link)
    got: list[AgentState] = []
    b.subscribe_states(got.append)
    a.publish(GOOD)
    net.flush()
    for t_s in (0.0, 0.1, 0.2):
        clock.sleep_until(t_s)
        assert b.pump(t_s) == 0
    clock.sleep_until(0.3)
    assert b.pump(0.3) == 1 and got == [GOOD]
    assert emulator.counters()["a->b"]["delivered"] == 1
