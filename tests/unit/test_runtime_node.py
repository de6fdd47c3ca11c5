"""AgentNode: the agent, ticked on a manual clock over an in-memory bus with sim vehicles."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from swarmform.config import SwarmformConfig, load_config_text
from swarmform.console.commands import SlotPlanner
from swarmform.console.status import STATE_LATENCY_KEY as CONSOLE_LATENCY_KEY
from swarmform.runtime.clock import ManualClock
from swarmform.runtime.modes import Mode
from swarmform.runtime.node import AgentNode
from swarmform.runtime.vehicle import FloatArray, VehicleEstimate
from swarmform.transport.memory import MemoryBus, MemoryNetwork
from swarmform.transport.messages import (
    STATE_LATENCY_KEY,
    AgentState,
    ModeCommand,
    ModeCommandName,
    RateCommand,
    Telemetry,
)
from swarmform.vehicles import open_agent_vehicle
from swarmform.vehicles.sim import SimVehicle

IDS = ("a", "b", "c", "d")
DT_S = 0.1


def config(
    vehicle: str = "sim://", failsafe: str = "hold", controller: str = "", **runtime: object
) -> SwarmformConfig:
    agents = "".join(f'[[swarm.agents]]\nid = "{i}"\nvehicle = "{vehicle}"\n' for i in IDS)
    extra = "".join(f"{k} = {str(v).lower()}\n" for k, v in runtime.items())
    return load_config_text(
        f'[swarm]\nname = "t"\ninitial_eta = [0.0, 6.0, 6.0, 0.0, 0.0]\n{agents}'
        f"[controller]\nrate_hz = 10.0\n{controller}"
        f'[operator]\nhold_after_s = 0.5\noperator_lost_after_s = 1.0\nfailsafe = "{failsafe}"\n'
        "[sim]\nestimate_noise = false\n"
        f"[runtime]\n{extra}"
    )


class Recording(SimVehicle):
    """A sim vehicle that also keeps every reference it was sent."""

    sent: list[tuple[FloatArray, FloatArray | None]]

    def send_reference(
        self, position_m: FloatArray, altitude_m: float, velocity_m_s: FloatArray | None = None
    ) -> None:
        self.sent.append((np.array(position_m), velocity_m_s))
        super().send_reference(position_m, altitude_m, velocity_m_s)


class NoFixUntil(SimVehicle):
    """A sim vehicle that reports no estimate before `fix_at_s` (an autopilot's EKF warming)."""

    fix_at_s = 1.0
    now_s = 0.0

    def poll(self, now_s: float) -> None:
        self.now_s = now_s
        super().poll(now_s)

    def estimate(self) -> VehicleEstimate | None:  # type: ignore[override]
        return None if self.now_s < self.fix_at_s else super().estimate()


class BadCovariance(SimVehicle):
    """A sim vehicle whose estimate reports `covariance` (an EKF gone wrong, a buggy driver)
    when one is set."""

    covariance: FloatArray | None = None

    def estimate(self) -> VehicleEstimate | None:  # type: ignore[override]
        real = super().estimate()
        if real is None or self.covariance is None:
            return real
        return dataclasses.replace(real, covariance_m2=self.covariance)


class Swarm:
    """Four nodes, a hand-driven operator bus and a probe on one memory network."""

    def __init__(self, cfg: SwarmformConfig, vehicle_class: type[SimVehicle] = SimVehicle) -> None:
        self.clock = ManualClock()
        self.network = MemoryNetwork("t", self.clock)
        self.nodes: list[AgentNode] = []
        for agent_id in IDS:
            vehicle = open_agent_vehicle(cfg, agent_id, self.clock, seed=1)
            assert isinstance(vehicle, SimVehicle)
            vehicle.__class__ = vehicle_class  # same state, the test's behaviour on top
            if isinstance(vehicle, Recording):
                vehicle.sent = []
            bus = self.network.bus(agent_id)
            self.nodes.append(AgentNode(cfg, agent_id, bus, vehicle, self.clock))
        self.operator = self.network.bus("operator")
        self.probe = self.network.bus("probe")
        self.states: list[AgentState] = []
        self.telemetry: list[Telemetry] = []
        self.probe.subscribe_states(self.states.append)
        self.probe.subscribe_telemetry(self.telemetry.append)
        for node in self.nodes:
            node.start()
        self.k = 0
        self.seq = 0
        self.slots = SlotPlanner.from_config(cfg)

    @property
    def now_s(self) -> float:
        return self.k * DT_S

    def rate(self, t_y: float = 0.0, deadman: bool = True) -> None:
        self.seq += 1
        self.operator.publish(
            RateCommand(
                sender_id="operator",
                seq=self.seq,
                sent_time_s=self.now_s,
                eta_rate=(0.0, 0.0, 0.0, 0.0, t_y),
                deadman=deadman,
            )
        )

    def command(
        self,
        name: ModeCommandName,
        shape: str | None = None,
        lead_s: float = 0.0,
        assignment: tuple[int, ...] | str | None = "plan",
    ) -> None:
        """A mode command; a shape command carries the console's slot assignment unless
        `assignment` says otherwise (None: none, a tuple: that one)."""
        if name == "shape" and assignment == "plan":
            assert shape is not None
            assignment = self.slots.assignment(shape)
            self.slots.commit(shape, assignment)
        elif not isinstance(assignment, tuple):
            assignment = None
        self.seq += 1
        self.operator.publish(
            ModeCommand(
                sender_id="operator",
                seq=self.seq,
                sent_time_s=self.now_s,
                command=name,
                shape=shape,
                effective_time_s=self.now_s + lead_s if name == "shape" else None,
                assignment=assignment,
            )
        )

    def tick(self, ticks: int = 1, rate: float | None = None) -> None:
        """Like the simulator: deliver, then tick every node; the operator streams `rate`."""
        for _ in range(ticks):
            if rate is not None:
                self.rate(rate)
            self.clock.sleep_until(self.now_s)
            self.network.flush()
            for node in self.nodes:
                node.tick(self.now_s)
            self.k += 1

    def modes(self) -> set[Mode]:
        return {node.mode for node in self.nodes}

    def states_of(self, agent_id: str) -> list[AgentState]:
        self.network.flush()
        return [s for s in self.states if s.sender_id == agent_id]


def test_every_tick_publishes_a_state_through_the_codec() -> None:
    swarm = Swarm(config())
    swarm.tick(5)
    states = swarm.states_of("a")
    assert [s.seq for s in states] == [1, 2, 3, 4, 5]
    assert [s.tick_time_s for s in states] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    last = states[-1]
    assert last.mode == "idle" and last.healthy and last.airborne and last.position_valid
    vehicle = swarm.nodes[0].vehicle
    truth = vehicle.ground_truth_m()
    assert truth is not None and last.true_position_m == pytest.approx(tuple(truth))
    assert {t.sender_id for t in swarm.telemetry} == set(IDS)  # telemetry at 2 Hz too
    assert STATE_LATENCY_KEY == CONSOLE_LATENCY_KEY


def test_a_state_rate_below_the_tick_rate_sends_every_other_tick_and_on_mode_changes() -> None:
    """Issue 12: `state_rate_hz = 5` at 10 Hz ticks halves the states; a mode change is sent
    at once, between periods; the neighbours keep flying the formation on the halved stream,
    none of them late or stale."""
    swarm = Swarm(config(controller="state_rate_hz = 5.0\n"))
    swarm.tick(6)
    assert [s.tick_time_s for s in swarm.states_of("a")] == pytest.approx([0.0, 0.2, 0.4])
    swarm.command("activate")
    swarm.tick(1)  # t = 0.6: due anyway
    swarm.tick(1)  # t = 0.7: not due, and the mode has not changed since
    assert [s.tick_time_s for s in swarm.states_of("a")][3:] == pytest.approx([0.6])
    swarm.command("hold")
    swarm.tick(1)  # t = 0.8: due
    swarm.command("resume")
    swarm.tick(1)  # t = 0.9: not due, but hold -> active is news
    states = swarm.states_of("a")
    assert [s.tick_time_s for s in states][4:] == pytest.approx([0.8, 0.9])
    assert [s.mode for s in states[-3:]] == ["active", "hold", "active"]
    assert [s.seq for s in states] == list(range(1, len(states) + 1))
    swarm.tick(40, rate=0.5)
    assert {n.mode for n in swarm.nodes} == {Mode.ACTIVE}
    assert all(n.planner.eta[4] > 1.5 for n in swarm.nodes)  # flying the commanded t_y
    last = swarm.nodes[0].last
    assert last is not None and last.output.neighbours
    assert not any(v.stale or v.late for v in last.output.neighbours.values())
    spread = np.ptp([n.planner.eta for n in swarm.nodes], axis=0)
    assert float(np.max(spread)) < 0.05  # the copies agree (consensus on extrapolated data)


def test_without_an_estimate_the_slot_is_not_published_as_a_position() -> None:
    """Issue 13 item 3: until the vehicle reports, the state says it has no position."""
    swarm = Swarm(config(), NoFixUntil)
    swarm.tick(15)
    states = swarm.states_of("b")
    early = [s for s in states if s.tick_time_s is not None and s.tick_time_s < 1.0]
    late = [s for s in states if s.tick_time_s is not None and s.tick_time_s >= 1.0]
    assert early and all(not s.position_valid and not s.healthy for s in early)
    assert late and all(s.position_valid and s.healthy for s in late)
    estimate = swarm.nodes[1].vehicle.estimate()
    assert estimate is not None and late[-1].position_m == pytest.approx(tuple(estimate.position_m))


def test_the_reference_carries_its_velocity_of_this_tick() -> None:
    swarm = Swarm(config(autostart=True), Recording)
    swarm.tick(30, rate=1.0)  # t_y at 1 m/s
    vehicle = swarm.nodes[0].vehicle
    assert isinstance(vehicle, Recording)
    sent = vehicle.sent
    assert len(sent) == 30
    for (previous, _), (position, velocity) in itertools.pairwise(sent):
        assert velocity is not None
        np.testing.assert_allclose(velocity, (position - previous) / DT_S, atol=1e-12)
    last_velocity = sent[-1][1]
    assert last_velocity is not None
    np.testing.assert_allclose(last_velocity, [0.0, 1.0], atol=0.02)


def test_a_shape_command_morphs_instead_of_jumping() -> None:
    """A shape change used to move every slot at once (metres in one tick); it now blends the
    base with the console's assignment: no reference moves more than v_max dt per tick, the
    feed-forward stays within v_max, and every node ends in the same new base."""
    swarm = Swarm(config(autostart=True), Recording)
    swarm.tick(3, rate=0.0)
    swarm.command("shape", "line")
    swarm.tick(120, rate=0.0)
    v_max = swarm.nodes[0].config.controller.v_max_m_s
    for node in swarm.nodes:
        vehicle = node.vehicle
        assert isinstance(vehicle, Recording)
        jumps = [float(np.hypot(*(b[0] - a[0]))) for a, b in itertools.pairwise(vehicle.sent)]
        speeds = [float(np.hypot(*v)) for _, v in vehicle.sent if v is not None]
        assert max(jumps) <= v_max * DT_S * (1 + 1e-9)
        assert max(jumps) > 0.01  # it did move
        assert max(speeds) <= v_max * (1 + 1e-9)
        assert node.planner.safety.morph is None  # finished
        assert node.planner.safety.counters.guard_acted == 0
    bases = {tuple(np.round(n.planner.formation.base_m.ravel(), 9)) for n in swarm.nodes}
    assert len(bases) == 1
    assert np.allclose(swarm.nodes[0].planner.formation.base_m[:, 1], 0.0)  # a line along x


def test_a_shape_command_without_a_valid_assignment_is_refused_and_counted() -> None:
    swarm = Swarm(config(autostart=True))
    swarm.tick(2, rate=0.0)
    before = swarm.nodes[0].planner.formation.base_m.copy()
    swarm.command("shape", "line", assignment=None)
    swarm.tick(2, rate=0.0)
    swarm.command("shape", "circle", assignment=(0, 1, 2))  # a permutation, of 3 not 4
    swarm.tick(12, rate=0.0)
    for node in swarm.nodes:
        assert node.shape == "grid"
        assert node.planner.safety.counters.shape_refused == 2
        np.testing.assert_array_equal(node.planner.formation.base_m, before)
        assert any("refused" in w for w in node.warnings)
    last = {t.sender_id: t for t in swarm.telemetry}
    assert {t.shape_refused for t in last.values()} == {2}


def test_a_shape_switch_whose_paths_meet_is_refused() -> None:
    """Swapping two drones straight through each other meets at the midpoint: refused by
    every node, with the reason."""
    swarm = Swarm(config(autostart=True))
    swarm.tick(2, rate=0.0)
    # grid -> grid with drones 0 and 3 (opposite corners) swapped: their paths cross at 0
    swarm.command("shape", "grid", assignment=(3, 1, 2, 0))
    swarm.tick(12, rate=0.0)
    for node in swarm.nodes:
        assert node.planner.safety.counters.shape_refused == 1
        assert any("paths of a and d meet" in w for w in node.warnings), node.warnings


def test_operator_loss_holds_then_returns_to_formation_flight() -> None:
    swarm = Swarm(config())
    swarm.command("activate")
    swarm.tick(10, rate=0.5)
    assert swarm.modes() == {Mode.ACTIVE}
    swarm.tick(10)  # the operator went silent: 1 s later every node fails safe
    assert swarm.modes() == {Mode.ACTIVE}
    swarm.tick(2)
    assert swarm.modes() == {Mode.FAILSAFE_HOLD}
    assert all(n.operator_failsafe for n in swarm.nodes)
    frozen = [n.planner.eta.copy() for n in swarm.nodes]
    swarm.tick(5)
    for node, eta in zip(swarm.nodes, frozen, strict=True):
        np.testing.assert_array_equal(node.planner.eta, eta)
    swarm.tick(1, rate=0.0)  # the operator is back
    assert swarm.modes() == {Mode.ACTIVE}
    assert not any(n.operator_failsafe for n in swarm.nodes)
    swarm.tick(10)
    telemetry = [t for t in swarm.telemetry if t.sender_id == "c"]
    assert any(t.operator_failsafe and t.mode == "failsafe_hold" for t in telemetry)
    assert telemetry[-1].last_mode_seq_acked == 1


def test_operator_loss_lands_and_the_landing_ends_on_the_ground() -> None:
    swarm = Swarm(config(failsafe="land"))
    swarm.command("activate")
    swarm.tick(5, rate=0.0)
    swarm.tick(12)
    assert swarm.modes() == {Mode.FAILSAFE_LAND}
    swarm.tick(1, rate=0.0)  # landing on operator loss is not undone by its return
    assert swarm.modes() == {Mode.FAILSAFE_LAND}
    swarm.tick(20, rate=0.0)  # 1.3 m at 1 m/s
    assert swarm.modes() == {Mode.LANDED}
    last = swarm.states_of("d")[-1]
    assert last.mode == "landed" and not last.airborne


def test_formation_flight_waits_for_the_take_off() -> None:
    swarm = Swarm(config(vehicle="sim://?start=ground"), Recording)
    swarm.command("activate")
    swarm.tick(10, rate=1.0)
    assert swarm.modes() == {Mode.ACTIVE}
    for node in swarm.nodes:  # on the ground: η frozen, nothing sent to the vehicle
        vehicle = node.vehicle
        assert isinstance(vehicle, Recording) and vehicle.sent == []
        np.testing.assert_array_equal(node.planner.eta, [0.0, 6.0, 6.0, 0.0, 0.0])
    swarm.command("takeoff")
    swarm.tick(20, rate=1.0)
    assert swarm.modes() == {Mode.ACTIVE}
    assert all(n.planner.eta[4] > 0.5 for n in swarm.nodes)  # flying the commanded t_y
    assert all(s.airborne for s in swarm.states_of("a")[-5:])


def test_estop_latches_in_the_node_until_resume() -> None:
    swarm = Swarm(config(autostart=True))
    swarm.tick(2, rate=0.0)
    swarm.command("estop")
    swarm.tick(1, rate=0.0)
    swarm.command("activate")
    swarm.command("land")
    swarm.tick(3, rate=0.0)
    assert swarm.modes() == {Mode.ESTOP}
    swarm.command("resume")
    swarm.tick(1, rate=0.0)
    assert swarm.modes() == {Mode.ACTIVE}


def test_a_shape_command_switches_every_node_at_its_effective_time() -> None:
    swarm = Swarm(config(autostart=True))
    swarm.tick(2, rate=0.0)
    swarm.command("shape", "line", lead_s=0.5)
    switched_at: dict[str, float] = {}
    for _ in range(10):
        swarm.tick(1, rate=0.0)
        for node in swarm.nodes:
            if node.shape == "line" and node.agent_id not in switched_at:
                switched_at[node.agent_id] = node.last.time_s if node.last else -1.0
    assert set(switched_at) == set(IDS)
    # Sent at 0.2 s for 0.2 + 0.5 s (operator and nodes share the clock, delivery takes no
    # time here): every node starts its morph at the same tick, 0.7 s ...
    assert list(switched_at.values()) == pytest.approx([0.7] * 4)
    swarm.tick(120, rate=0.0)
    # ... and ends in the same base: a line along x
    bases = {tuple(np.round(n.planner.formation.base_m[:, 1], 9)) for n in swarm.nodes}
    assert bases == {(0.0, 0.0, 0.0, 0.0)}
    assert {t.late_commands for t in swarm.telemetry} == {0}


def test_a_shape_command_past_its_instant_is_applied_on_receipt_and_reported() -> None:
    """A retry that arrives after the agreed instant cannot switch with the others: the node
    applies it at once and says so in its telemetry, which the console shows."""
    swarm = Swarm(config(autostart=True))
    swarm.tick(2, rate=0.0)
    swarm.command("shape", "line", lead_s=-0.3)
    swarm.tick(12, rate=0.0)
    assert {n.shape for n in swarm.nodes} == {"line"}
    last = {t.sender_id: t for t in swarm.telemetry}
    assert set(last) == set(IDS) and {t.late_commands for t in last.values()} == {1}


@pytest.mark.parametrize(
    ("covariance", "reason"),
    [
        (np.array([[np.nan, 0.0], [0.0, 0.01]]), "own_sigma_invalid"),
        (-0.01 * np.eye(2), "own_sigma_invalid"),
        (np.array([[0.01, 0.5], [0.5, 0.01]]), "own_sigma_invalid"),  # indefinite
        (1e12 * np.eye(2), "own_sigma_cap"),
    ],
)
def test_a_vehicle_covariance_that_says_nothing_is_capped_counted_and_reported(
    covariance: FloatArray, reason: str
) -> None:
    """The vehicle's Σ enters at the node: one that is not a covariance (NaN, not positive
    semi-definite) would drop the pairs' uncertainty term, one of 1e12 would ask 3e6 m of
    separation from every neighbour. The node plans with the cap, broadcasts the cap (so its
    neighbours avoid it as the same obstacle), says it is unhealthy, counts and warns."""
    swarm = Swarm(config(autostart=True), BadCovariance)
    bad = swarm.nodes[0].vehicle
    assert isinstance(bad, BadCovariance)
    bad.covariance = covariance
    swarm.tick(12, rate=0.0)
    node = swarm.nodes[0]
    cap_m = node.config.max_sigma_m("a")
    states = [m for m in swarm.states if m.sender_id == "a"]
    assert states and all(not m.healthy for m in states)
    xx, xy, yy = states[-1].covariance_m2
    lam = 0.5 * (xx + yy) + np.hypot(0.5 * (xx - yy), xy)
    assert np.isfinite([xx, xy, yy]).all() and lam == pytest.approx(cap_m**2)
    assert node.last is not None and np.isfinite(node.last.covariance_m2).all()
    assert node.planner.own_refused == {reason: 12}
    tm = [t for t in swarm.telemetry if t.sender_id == "a"][-1]
    assert tm.rejected.get(reason, 0) > 0
    assert any("vehicle covariance" in w and "cap" in w for w in tm.warnings), tm.warnings
    # the others have the healthy default and count nothing
    assert all(n.planner.own_refused == {} for n in swarm.nodes[1:])
    assert all(m.healthy for m in swarm.states if m.sender_id == "b")


def test_a_closed_node_fails_loudly_instead_of_flying_deaf() -> None:
    swarm = Swarm(config())
    bus = swarm.nodes[0].bus
    assert isinstance(bus, MemoryBus)
    swarm.nodes[0].close()
    with pytest.raises(RuntimeError, match="closed"):
        swarm.nodes[0].tick(1.0)


class Faulty(SimVehicle):
    """A sim vehicle whose `poll` raises from `fail_at_s` on and which logs hold/land calls."""

    fail_at_s = float("inf")
    calls: list[str]

    def poll(self, now_s: float) -> None:
        if now_s >= self.fail_at_s:
            raise OSError("serial link gone")
        super().poll(now_s)

    def hold(self) -> None:
        self.calls.append("hold")
        super().hold()

    def land(self) -> None:
        self.calls.append("land")
        super().land()


def _faulty_swarm(cfg: SwarmformConfig) -> Swarm:
    swarm = Swarm(cfg, Faulty)
    for node in swarm.nodes:
        assert isinstance(node.vehicle, Faulty)
        node.vehicle.calls = []
    return swarm


def test_a_planner_fault_holds_the_vehicle_and_the_failsafe_lands(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Issue 9: an exception in the tick must end in a hold, never in a vehicle left alone."""
    swarm = _faulty_swarm(config(autostart=True))
    swarm.tick(5, rate=0.5)
    node = swarm.nodes[1]

    def broken(*_args: object, **_kwargs: object) -> None:
        raise ValueError("zero-size array to reduction operation minimum")

    node.planner.tick = broken  # type: ignore[method-assign]
    with caplog.at_level("ERROR", logger="swarmform.agent"):
        swarm.tick(1, rate=0.5)  # no exception escapes the node
    vehicle = node.vehicle
    assert isinstance(vehicle, Faulty)
    assert vehicle.calls == ["hold", "land"]  # held at once, then the configured failsafe
    assert node.mode is Mode.LANDING and node.faults == 1
    assert "Traceback" in caplog.text and "zero-size array" in caplog.text
    swarm.tick(30, rate=0.5)  # the planner still raises every tick: no new hold or land
    assert node.mode is Mode.LANDED and vehicle.calls == ["hold", "land"]
    assert node.faults == 31
    assert {n.mode for n in swarm.nodes if n is not node} == {Mode.ACTIVE}
    telemetry = [t for t in swarm.telemetry if t.sender_id == "b"]
    assert telemetry[-1].faults >= 30
    assert any("fault: ValueError" in w for w in telemetry[-1].warnings)
    assert swarm.states_of("b")[-1].mode == "landed"  # it kept publishing


def test_a_vehicle_io_fault_holds_once_and_keeps_reporting() -> None:
    swarm = _faulty_swarm(config(autostart=True, fault_failsafe='"hold"'))
    vehicle = swarm.nodes[2].vehicle
    assert isinstance(vehicle, Faulty)
    vehicle.fail_at_s = 0.5
    swarm.tick(20, rate=0.5)
    node = swarm.nodes[2]
    assert node.mode is Mode.HOLD
    assert node.faults == 15  # every tick from 0.5 s raised …
    assert vehicle.calls == ["hold", "hold"]  # … the first held and the failsafe held; no toggling
    states = swarm.states_of("c")
    assert len(states) == 20 and states[-1].mode == "hold"


def test_a_far_future_command_seq_is_refused_and_the_real_land_acknowledged() -> None:
    """Issue 9 item 6 through the node: seq 1e14 no longer locks the operator out, and the
    telemetry acknowledges the exact seq of the land, which a console checks."""
    swarm = Swarm(config(autostart=True))
    swarm.tick(2, rate=0.0)
    swarm.operator.publish(
        ModeCommand(sender_id="operator", seq=10**14, sent_time_s=0.2, command="hold")
    )
    swarm.tick(2, rate=0.0)
    assert swarm.modes() == {Mode.ACTIVE}  # the hold with the impossible seq was refused
    swarm.command("land")
    land_seq = swarm.seq
    swarm.tick(8, rate=0.0)
    assert swarm.modes() == {Mode.LANDING} or swarm.modes() == {Mode.LANDED}
    last = [t for t in swarm.telemetry if t.sender_id == "a"][-1]
    assert land_seq in last.mode_seqs_acked and 10**14 not in last.mode_seqs_acked
    assert last.rejected["operator_future_seq"] == 1
    assert any("operator messages refused" in w for w in last.warnings)


def test_telemetry_counts_refused_neighbour_states_by_reason() -> None:
    swarm = Swarm(config(autostart=True))
    swarm.tick(3, rate=0.0)
    old = swarm.states_of("c")[0]  # c's first state, published again on c's own key
    swarm.nodes[2].bus.publish(old)
    swarm.tick(8, rate=0.0)
    last = [t for t in swarm.telemetry if t.sender_id == "a"][-1]
    assert last.neighbour_rejected.get("out_of_order", 0) >= 1
