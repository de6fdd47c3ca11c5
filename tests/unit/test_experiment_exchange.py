"""EmulatedExchange: states through memory buses, the real codec and netem links, on the manual
clock (the path the in-process experiment runs take)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from swarmform.experiment.exchange import EmulatedExchange, phases_for
from swarmform.netem import NetemProfile, NetworkEmulator, profile_from_mapping
from swarmform.runtime.clock import ManualClock
from swarmform.transport.codec import RejectReason
from swarmform.transport.memory import MemoryBus, MemoryNetwork
from swarmform.transport.messages import AgentState, RateCommand
from tests.builders import agent_state

IDS = ("a0", "a1", "a2")
DT_S = 0.1


def state(sender: str, seq: int, t_s: float) -> AgentState:
    return agent_state(
        sender,
        seq,
        sent_time_s=t_s,
        eta=(0.1, 2.0, 3.0, float(seq), -1.0),
        position_m=(1.0, 2.0),
        covariance_m2=(0.01, 0.0, 0.02),
        eta_rate=(0.0, 0.0, 0.0, 1.0, 0.0),
    )


class Swarm:
    """Three buses on one memory network, each receiving through the exchange's links."""

    def __init__(self, exchange: EmulatedExchange) -> None:
        self.clock = ManualClock()
        self.exchange = exchange
        self.network = MemoryNetwork("t", self.clock, track_neighbour_age=True)
        self.got: dict[str, list[AgentState]] = {i: [] for i in IDS}
        self.buses: dict[str, MemoryBus] = {}
        self.operator: dict[str, list[RateCommand]] = {i: [] for i in IDS}
        for i in IDS:
            bus = self.network.bus(
                i, link_emulation=exchange.link, link_phase_s=exchange.phase_s(i)
            )
            bus.subscribe_states(self.got[i].append)
            bus.subscribe_operator(self.operator[i].append, lambda _m: None)
            self.buses[i] = bus

    def tick(self, k: int, on_receive: Mapping[str, list[AgentState]] | None = None) -> None:
        """The simulator's order: deliver what was published, every agent pumps, every agent
        publishes."""
        t_s = k * DT_S
        self.clock.sleep_until(t_s)
        self.network.flush()
        for i in IDS:
            self.buses[i].pump(t_s)
        for i in IDS:
            self.buses[i].publish(state(i, k + 1, t_s))

    def stats(self) -> dict[str, object]:
        return self.exchange.stats(self.network)


def fly(exchange: EmulatedExchange, ticks: int) -> Swarm:
    swarm = Swarm(exchange)
    for k in range(ticks):
        swarm.tick(k)
    swarm.network.flush()  # as the simulator's end: the last states reach the links
    return swarm


def emulator(spec: str, seed: int = 1) -> NetworkEmulator:
    return NetworkEmulator(NetemProfile.uniform(spec), seed)


def test_clean_link_delivers_every_state_unchanged_at_the_next_tick() -> None:
    swarm = fly(EmulatedExchange(IDS, emulator("")), 20)
    a1_from_a0 = [s for s in swarm.got["a1"] if s.sender_id == "a0"]
    assert [s.seq for s in a1_from_a0] == list(range(1, 20))
    first = a1_from_a0[0]
    np.testing.assert_array_equal(first.eta_array, [0.1, 2.0, 3.0, 1.0, -1.0])
    np.testing.assert_array_equal(first.covariance_matrix_m2, [[0.01, 0.0], [0.0, 0.02]])
    np.testing.assert_array_equal(np.array(first.eta_rate), [0.0, 0.0, 0.0, 1.0, 0.0])
    stats = swarm.stats()
    assert stats["messages_sent"] == 20 * 3 * 2
    assert stats["messages_delivered"] == 19 * 3 * 2
    assert stats["messages_dropped"] == 0
    assert stats["mean_neighbour_data_age_s"] == pytest.approx(DT_S)
    assert stats["never_heard"] == 0


def test_loss_and_delay_are_the_profiles() -> None:
    stats = fly(EmulatedExchange(IDS, emulator("loss random 30% delay 250ms")), 2000).stats()
    assert stats["delivered_fraction"] == pytest.approx(0.70, abs=0.02)
    assert stats["link_mean_delay_s"] == pytest.approx(0.25, abs=1e-9)
    # Delivered 250 ms after sending, seen at the next tick (300 ms), older while losses last.
    assert float(stats["mean_neighbour_data_age_s"]) > 0.3  # type: ignore[arg-type]


def test_corrupted_payloads_are_rejected_by_the_real_decoder() -> None:
    stats = fly(EmulatedExchange(IDS, emulator("corrupt 100%")), 300).stats()
    assert stats["messages_corrupted"] == stats["messages_sent"]
    # A flipped bit usually breaks the msgpack map or a type; some land in a float mantissa.
    rejected, decoded = int(stats["messages_rejected"]), int(stats["messages_decoded"])  # type: ignore[call-overload]
    assert rejected > 0.3 * int(stats["messages_delivered"])  # type: ignore[call-overload]
    assert rejected + decoded == stats["messages_delivered"]
    assert set(stats["rejected"]) <= {r.value for r in RejectReason}  # type: ignore[call-overload]
    assert "malformed" in stats["rejected"]  # type: ignore[operator]


def test_partition_and_schedule_cut_exactly_the_named_links() -> None:
    profile = profile_from_mapping(
        {"default": "", "schedule": [{"at_s": 1.0, "partition": [["a0"], ["a1", "a2"]]}]}
    )
    swarm = fly(EmulatedExchange(IDS, NetworkEmulator(profile, 1)), 30)
    late_from_a0 = [s for s in swarm.got["a1"] if s.sender_id == "a0" and s.sent_time_s >= 1.0]
    assert late_from_a0 == []
    late_a2_to_a1 = [s for s in swarm.got["a1"] if s.sender_id == "a2" and s.sent_time_s >= 1.0]
    assert len(late_a2_to_a1) == 19
    assert swarm.stats()["messages_partitioned"] == 20 * 4


def test_tick_phases_spread_the_delay_over_whole_ticks() -> None:
    phases = phases_for(IDS, DT_S, seed=4)
    assert all(0.0 <= p < DT_S for p in phases.values())
    assert phases == phases_for(IDS, DT_S, seed=4)
    # 150 ms: always 2 ticks without phases; ceil((150 ms + φ_src − φ_dst) / Δt) with them.
    ticks_taken = set()
    for seed in range(6):
        phases = phases_for(IDS, DT_S, seed)
        swarm = Swarm(EmulatedExchange(IDS, emulator("delay 150ms"), tick_phases_s=phases))
        for k in range(6):
            before = {i: len(swarm.got[i]) for i in IDS}
            swarm.tick(k)
            for i in IDS:
                for s in swarm.got[i][before[i] :]:
                    ticks_taken.add(round((k * DT_S - s.sent_time_s) / DT_S))
    assert ticks_taken <= {1, 2, 3}
    assert len(ticks_taken) >= 2


def test_the_operator_link_is_not_counted_with_the_state_links() -> None:
    """Operator messages use their own (clean) links; the statistics are agent ↔ agent only."""
    exchange = EmulatedExchange(IDS, emulator("loss random 50%"))
    swarm = Swarm(exchange)
    operator = swarm.network.bus("operator")
    for k in range(50):
        swarm.tick(k)
        operator.publish(
            RateCommand(
                sender_id="operator",
                seq=k,
                sent_time_s=k * DT_S,
                eta_rate=(0.0,) * 5,
                deadman=True,
            )
        )
    stats = swarm.stats()
    assert stats["messages_sent"] == 50 * 3 * 2
    # The operator links exist and carried (lossy here) messages, but are not counted.
    into_a0 = exchange.links_into("a0").counters()
    assert set(into_a0) == {"a1->a0", "a2->a0", "operator->a0"}  # what a0's telemetry reports
    assert into_a0["operator->a0"]["sent"] == 49
    assert 0 < len(swarm.operator["a0"]) < 49
    assert stats["delivered_fraction"] == pytest.approx(0.5, abs=0.1)
