"""`AgentNode`: one drone's agent, the same object in an agent process and in the simulator.

A node is wired to a bus (Zenoh `transport.bus.Bus` in a process, `transport.memory.MemoryBus`
in the simulator), a vehicle (`runtime.vehicle.Vehicle`) and a clock, and is ticked at the
controller rate by its owner (`runtime.loop.run_periodic` in a process, the simulator's own
schedule in process). Each tick it:

1. pumps the bus (link emulation delivers what is due) and polls the vehicle;
2. takes what the bus callbacks stored in the inbox since the last tick: neighbour states into
   the formation planner (`FormationAgent`), operator messages into `CommandState`, liveliness;
3. turns due operator commands, the operator-link watchdog and the vehicle's touchdown into
   events of the mode machine (`runtime.modes`) and tells the vehicle what the accepted
   transitions require (take off, land, hold); applies the shape in force;
4. steps the planner while the mode plans and the vehicle can fly, and sends the reference
   (with its velocity of this tick, at most v_max, as a feed-forward) to the vehicle;
5. publishes its `AgentState` at `controller.state_rate_hz` (every tick up to 10 Hz by
   default, and at once on a mode change) and its `Telemetry` at `runtime.telemetry_rate_hz`.

Bus callbacks run on the transport's threads: they only append to the inbox under its lock;
every decision is taken on the ticking thread. Nothing here reads a clock of its own (the
injected one stamps arrivals and publications), so a manual clock makes a node deterministic.

Until its vehicle reports an estimate a node does not pretend to know where it is: its state
says `healthy = False` and `position_valid = False` (issue 13), and carries its reference in
`position_m` only as a placeholder.

A vehicle takeover (`Vehicle.takeover()`: the autopilot flies the drone on its own, e.g. its
offboard-loss failsafe) is seen at the tick that polls it: the node logs and warns once per
takeover, counts it (`Telemetry.takeovers`, the reason in `Telemetry.takeover`) and enters
`Mode.TAKEOVER`, where it sends no formation setpoints and never calls `hold()` (nor on a
fault or at close): the autopilot's choice stays in charge (`runtime.modes`). Its state says
`healthy = False` (the vehicle's estimate does), so neighbours avoid it as an obstacle.

Formation flight starts with a planned join (issue 13): at the first tick the node plans with a
flying vehicle (after take-off, an `activate`, a takeover), the drones need not be at their
slots. If this drone is farther than v_max·Δt from its slot, the planner starts a morph from
the base that puts every drone where it is under the current η (its own estimate, the healthy
neighbours' latest reported positions; `core.morph.base_of_positions`) to the base in force,
each drone keeping its own slot: the references then go from the drones to their slots
under the morph's path pairs, the speed limit and the separation guard, instead of the
autopilot flying each straight to its slot. Each node takes its own snapshot when its own
vehicle starts flying, so copies started at different instants differ by what the drones moved
in between (nothing while they wait, hovering, for `activate`); η is not touched, and the
guard works on the neighbours' reports whatever the copies say.

Faults end in a hold: an exception anywhere in a tick (planner, vehicle I/O, bus) is caught,
its traceback logged, the vehicle told to hold at once, and the configured failsafe
(`runtime.fault_failsafe`, land by default) follows through the mode machine, as an operator
`land`/`hold` would; the node keeps ticking (publishing its state and telemetry, with the
fault counted in `Telemetry.faults` and named in its warnings), so no path leaves a vehicle
without a hold and the operator sees why. Only a closed node's tick raises.
"""

from __future__ import annotations

import logging
import math
import threading
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from swarmform import core
from swarmform.config.models import SwarmformConfig
from swarmform.core import morph as core_morph
from swarmform.runtime.clock import Clock
from swarmform.runtime.commands import CommandState
from swarmform.runtime.formation_agent import FormationAgent, TickOutput
from swarmform.runtime.loop import TickStats
from swarmform.runtime.modes import (
    COMMAND_EVENTS,
    FAILSAFE_EVENTS,
    KEEPS_SLOT,
    OPERATOR_FAILSAFE_CLEARED,
    OPERATOR_FAILSAFE_SET,
    PLANNING,
    TAKEN_OVER_FROM,
    Event,
    Mode,
    VehicleAction,
    initial_mode,
    step,
)
from swarmform.runtime.vehicle import FloatArray, Vehicle, VehicleEstimate
from swarmform.transport.messages import (
    STATE_LATENCY_KEY,
    AgentState,
    Message,
    ModeCommand,
    NeighbourStatus,
    RateCommand,
    Telemetry,
)

LOG = logging.getLogger("swarmform.agent")
FAULT_SAFE_MODES: Mapping[str, frozenset[Mode]] = {
    "land": frozenset({Mode.LANDING, Mode.LANDED, Mode.ESTOP, Mode.TAKEOVER}),
    "hold": frozenset({Mode.HOLD, Mode.LANDING, Mode.LANDED, Mode.ESTOP, Mode.TAKEOVER}),
}
"""Modes in which a fault needs no new hold: the failsafe (or something safer) is under way
(in `takeover`, the autopilot's own)."""
SHAPES = ("grid", "line", "circle", "triangle")

MAX_WARNINGS = 8
MAX_VEHICLE_WARNINGS = 4
LATENCY_WINDOW = 2000
ZERO_RATE = np.zeros(5)
ZERO_RATE.setflags(write=False)
OWN_LIMIT_WARNINGS: Mapping[str, str] = {
    "own_sigma_invalid": "vehicle covariance unusable (not a covariance): planning with the "
    "cap, reported unhealthy",
    "own_sigma_cap": "vehicle covariance beyond max_sigma_m: planning with the cap, reported "
    "unhealthy",
}
"""The warning for each of `FormationAgent.own_refused`'s reasons, the first time it acts."""


class RejectionSource(Protocol):
    def snapshot(self) -> dict[str, int]: ...


class NodeBus(Protocol):
    """The part of `transport.bus.Bus` a node uses (`transport.memory.MemoryBus` has it too)."""

    @property
    def rejections(self) -> RejectionSource: ...

    def publish(self, msg: Message) -> None: ...

    def subscribe_states(self, callback: Callable[[AgentState], None]) -> None: ...

    def subscribe_operator(
        self, rate_cb: Callable[[RateCommand], None], mode_cb: Callable[[ModeCommand], None]
    ) -> None: ...

    def subscribe_liveliness(self, on_change: Callable[[str, bool], None]) -> None: ...

    def declare_liveliness(self, agent_id: str) -> None: ...

    def pump(self, now_s: float) -> int: ...

    def close(self) -> None: ...


class LinkCounterSource(Protocol):
    """Receive-side link emulation counters by "src->dst" (`NetworkEmulator.counters`)."""

    def counters(self) -> Mapping[str, Mapping[str, float]]: ...


@dataclass
class Inbox:
    """What bus callbacks hand to the tick; guarded by `lock`."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    states: list[tuple[AgentState, float]] = field(default_factory=list)
    rates: list[tuple[RateCommand, float]] = field(default_factory=list)
    modes: list[tuple[ModeCommand, float]] = field(default_factory=list)
    liveliness: list[tuple[str, bool]] = field(default_factory=list)


@dataclass(frozen=True)
class NodeTick:
    """What one tick saw and did (the simulator's trace reads it)."""

    time_s: float
    mode: Mode
    estimate: VehicleEstimate | None
    covariance_m2: FloatArray
    output: TickOutput
    flying: bool


class AgentNode:
    """One drone's agent: inbox, mode machine, failsafes, planner, message building, tick."""

    def __init__(
        self,
        config: SwarmformConfig,
        agent_id: str,
        bus: NodeBus,
        vehicle: Vehicle,
        clock: Clock,
        *,
        autostart: bool = False,
        links: LinkCounterSource | None = None,
        seq_base: int = 0,
        wall_clock: Callable[[], float] | None = None,
    ) -> None:
        """`seq_base`: first sequence number (a process passes wall-clock milliseconds, so a
        restarted agent's states are newer than anything its previous run sent). `links`:
        the receive-side link emulation whose counters telemetry reports, if any.
        `wall_clock`: seconds since the epoch, against which operator seqs (wall-clock
        milliseconds of the console) are checked (`runtime.commands`); None uses `clock`, which
        fits the simulator, whose console counts from 1 on a clock that starts at 0."""
        self.config = config
        self.agent_id = agent_id
        self.bus = bus
        self.vehicle = vehicle
        self.clock = clock
        self.links = links
        self.planner = FormationAgent(config, agent_id)
        self.commands = CommandState(
            config.operator,
            initial_shape=config.swarm.shape,
            wall_time_s=clock.now_s if wall_clock is None else wall_clock,
            seq_margin_s=config.runtime.operator_seq_margin_s,
        )
        self.inbox = Inbox()
        self.mode = initial_mode(autostart or config.runtime.autostart)
        self.operator_failsafe = False
        self.stats = TickStats(config.controller.dt_s)
        self.warnings: list[str] = []
        self.last: NodeTick | None = None
        self.shape = self.commands.shape(clock.now_s())
        self._shape_seq: int | None = None
        self._agent_cfg = config.swarm.agent(agent_id)
        self._altitude_m = config.swarm.altitude_m
        self._dt_s = config.controller.dt_s
        self._v_max_m_s = config.controller.v_max_m_s
        self._telemetry_period_s = 1.0 / config.runtime.telemetry_rate_hz
        self._state_period_s = config.controller.state_period_s
        self._state_every_tick = config.controller.state_every_tick
        self._next_state_s = float("-inf")
        self._state_mode: Mode | None = None
        self._seq = seq_base
        self._telemetry_seq = seq_base
        self._alive: dict[str, bool] = {}
        self._next_telemetry_s = float("-inf")
        self._latencies_s = np.zeros(LATENCY_WINDOW)  # ring buffer of the newest state latencies
        self._latency_count = 0
        self._previous_reference_m: FloatArray | None = None
        self._guard_neighbours: tuple[str, ...] = ()
        self._holding = False
        self._closed = False
        self.faults = 0
        """Ticks that raised (each held the vehicle; `runtime.fault_failsafe` followed)."""
        self._refused_seen = 0
        self._own_limits_seen: set[str] = set()
        self.takeover: str | None = None
        """Why the vehicle's autopilot flies the drone on its own, or None (module doc)."""
        self._positions_m: dict[str, tuple[float, float]] = {}
        """Every healthy neighbour's latest reported position (real ones): a join's start."""
        self._was_flying = False
        self.joins = 0
        """Planned joins started (module doc)."""
        self.takeovers = 0
        """Takeovers seen since start (telemetry)."""

    # ------------------------------------------------------------ callbacks
    def _on_state(self, msg: AgentState) -> None:
        now_s = self.clock.now_s()
        with self.inbox.lock:
            self.inbox.states.append((msg, now_s))

    def _on_rate(self, msg: RateCommand) -> None:
        now_s = self.clock.now_s()
        with self.inbox.lock:
            self.inbox.rates.append((msg, now_s))

    def _on_mode(self, msg: ModeCommand) -> None:
        now_s = self.clock.now_s()
        with self.inbox.lock:
            self.inbox.modes.append((msg, now_s))

    def _on_liveliness(self, agent_id: str, alive: bool) -> None:
        with self.inbox.lock:
            self.inbox.liveliness.append((agent_id, alive))

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the vehicle, subscribe, and announce this agent's liveliness."""
        self.vehicle.start()
        self.bus.subscribe_states(self._on_state)
        self.bus.subscribe_operator(self._on_rate, self._on_mode)
        self.bus.subscribe_liveliness(self._on_liveliness)
        self.bus.declare_liveliness(self.agent_id)

    def close(self) -> None:
        """End of this node (its loop ended or failed): the vehicle is told to hold where it
        is, then the vehicle link and the bus are closed."""
        self._closed = True
        try:
            self._hold_vehicle("the node closes")
        finally:
            try:
                self.vehicle.close()
            finally:
                self.bus.close()

    # ----------------------------------------------------------------- tick
    def tick(self, now_s: float) -> None:
        """One control period at `now_s` (module doc, steps 1–5); a fault holds (module doc)."""
        if self._closed:
            raise RuntimeError(f"{self.agent_id}: tick on a closed node")
        try:
            self._tick(now_s)
        except Exception as error:
            self._on_fault(now_s, error)

    def _on_fault(self, now_s: float, error: Exception) -> None:
        """Hold now, log the traceback, let the failsafe follow, and still report."""
        self.faults += 1
        if self.faults <= 3 or self.faults % 100 == 0:
            LOG.error(
                "%s: fault #%d in the tick, holding the vehicle:\n%s",
                self.agent_id,
                self.faults,
                "".join(traceback.format_exception(error)),
            )
        self._warn(f"fault: {type(error).__name__}: {error}"[:200])
        failsafe = self.config.runtime.fault_failsafe
        safe = FAULT_SAFE_MODES[failsafe]
        if self.mode not in safe:
            # Once failing safe, a repeated fault must not toggle the vehicle between hold
            # and land every tick: it is already doing what the failsafe asks.
            try:
                self._hold_vehicle("a fault")
            except Exception:
                LOG.exception("%s: the vehicle refused the hold after a fault", self.agent_id)
            try:
                self.handle(Event.LAND if failsafe == "land" else Event.HOLD)
            except Exception:
                LOG.exception("%s: the %s failsafe failed after a fault", self.agent_id, failsafe)
        try:
            output = self.last.output if self.last is not None else self._frozen_output(now_s)
            covariance = np.asarray(self._agent_cfg.covariance_at(now_s), dtype=np.float64)
            estimate = self.vehicle.estimate()
            self._publish_state(now_s, estimate, output, covariance)
            self._publish_telemetry(now_s, estimate, output)
        except Exception:
            LOG.debug("%s: could not report the fault", self.agent_id, exc_info=True)

    def _frozen_output(self, now_s: float) -> TickOutput:
        eta = self.planner.eta.copy()
        return TickOutput(eta, self.planner.reference(), None, {}, moved=False)

    def _tick(self, now_s: float) -> None:
        self.bus.pump(now_s)
        self.vehicle.poll(now_s)
        estimate = self.vehicle.estimate()
        self._drain_inbox()
        self._apply_events(now_s, estimate)
        self._apply_takeover(estimate)
        if estimate is None:
            covariance = np.asarray(self._agent_cfg.covariance_at(now_s), dtype=np.float64)
            trusted = True
        else:
            covariance, trusted = self.planner.own_covariance(estimate.covariance_m2)
        airborne = estimate is not None and estimate.airborne
        flying = self.mode in PLANNING and (airborne or not self.vehicle.requires_takeoff)
        if flying and not self._was_flying:
            self._start_join(estimate)
            flying = self.mode in PLANNING  # a refused join holds
        self._was_flying = flying
        rate = self.commands.current_rate(now_s) if flying else ZERO_RATE
        output = self.planner.tick(now_s, covariance, rate, active=flying)
        self._note_own_limits()
        self._note_safety(output)
        reference_m = output.reference_m
        previous_m = self._previous_reference_m
        self._previous_reference_m = reference_m
        sent = flying or (self.mode in KEEPS_SLOT and airborne)
        if sent:
            velocity = self._feedforward_m_s(reference_m, previous_m)
            self.vehicle.send_reference(reference_m, self._altitude_m, velocity)
        # What the vehicle is told: the reference sent, else (holding, waiting for activate,
        # taken over, on the ground) where it is; never a slot it is not flying to, which
        # the neighbours' guards would avoid as if the drone were there.
        told_m = reference_m if sent or estimate is None else estimate.position_m
        if self._state_due(now_s):
            self._publish_state(now_s, estimate, output, covariance, told_m, trusted)
        if now_s >= self._next_telemetry_s:
            self._next_telemetry_s = now_s + self._telemetry_period_s
            self._publish_telemetry(now_s, estimate, output)
        self.last = NodeTick(now_s, self.mode, estimate, covariance, output, flying)

    def _state_due(self, now_s: float) -> bool:
        """Whether this tick sends the state: one per state period on the tick grid (half a
        tick of slack, so 20 Hz ticks carry exactly every other state at 10 Hz, and a rate
        that does not divide the tick rate keeps its mean), and at once on a mode change, so
        neighbours and monitors see a transition without waiting for the next period."""
        if self._state_every_tick:
            return True
        if now_s + 0.5 * self._dt_s < self._next_state_s:
            return self.mode is not self._state_mode
        period_s = self._state_period_s
        behind = self._next_state_s + period_s <= now_s
        self._next_state_s = now_s + period_s if behind else self._next_state_s + period_s
        return True

    def _note_safety(self, output: TickOutput) -> None:
        """Log and warn when the agent starts or stops holding; remember the guard's last
        neighbours (telemetry)."""
        safety = output.safety
        holding = safety is not None and safety.holding
        if safety is not None and safety.guard_acted:
            self._guard_neighbours = safety.guard_neighbours
        if holding and not self._holding:
            assert safety is not None
            text = f"holding: {safety.reason} ({', '.join(safety.pairs)})"
            LOG.warning("%s: %s", self.agent_id, text)
            self._warn(text)
        elif self._holding and not holding and output.moved:
            LOG.info("%s: constraints can be met again, resuming", self.agent_id)
        if output.moved:
            self._holding = holding

    def _feedforward_m_s(
        self, reference_m: FloatArray, previous_m: FloatArray | None
    ) -> FloatArray:
        """The reference's velocity over this tick, (ref − ref_prev)/Δt, as the autopilot's
        feed-forward; at most v_max: a jump of the reference (a shape switch moves every slot at
        once) is not a velocity any vehicle should be asked to fly."""
        if previous_m is None:
            return np.zeros(2)
        velocity: FloatArray = (reference_m - previous_m) / self._dt_s
        speed_m_s = math.hypot(velocity[0], velocity[1])
        if speed_m_s > self._v_max_m_s:
            velocity *= self._v_max_m_s / speed_m_s
        return velocity

    def _drain_inbox(self) -> None:
        inbox = self.inbox
        with inbox.lock:
            states, inbox.states = inbox.states, []
            rates, inbox.rates = inbox.rates, []
            modes, inbox.modes = inbox.modes, []
            liveliness, inbox.liveliness = inbox.liveliness, []
        for msg, received_s in states:
            self._latencies_s[self._latency_count % LATENCY_WINDOW] = received_s - msg.sent_time_s
            self._latency_count += 1
            xx, xy, yy = msg.covariance_m2
            self.planner.on_neighbour_state(
                msg.sender_id,
                msg.eta,
                ((xx, xy), (xy, yy)),
                msg.position_m,
                msg.healthy,
                msg.seq,
                received_s,
                sent_at_s=msg.sent_time_s if msg.tick_time_s is None else msg.tick_time_s,
                eta_rate=msg.eta_rate,
                reference_m=msg.reference_m,
            )
            if msg.position_valid and msg.healthy:
                self._positions_m[msg.sender_id] = msg.position_m
            else:  # not flying with us (no estimate, taken over): not part of a join
                self._positions_m.pop(msg.sender_id, None)
        for agent_id, alive in liveliness:
            if agent_id == self.agent_id:
                continue
            if self._alive.get(agent_id) and not alive:
                LOG.warning("%s: neighbour %s lost (liveliness)", self.agent_id, agent_id)
                self._warn(f"neighbour {agent_id} lost")
            self._alive[agent_id] = alive
            self.planner.on_liveliness(agent_id, alive)
        for rate, received_s in rates:
            self.commands.on_rate(rate, received_s)
        for mode, received_s in modes:
            self.commands.on_mode(mode, received_s)
        refused = sum(self.commands.refused.values())
        if refused > self._refused_seen:
            self._refused_seen = refused
            self._warn(f"operator messages refused: {dict(sorted(self.commands.refused.items()))}")

    def _note_own_limits(self) -> None:
        """Warn the first time each of the planner's own-input caps acts (the counts are in
        telemetry `rejected`)."""
        new = set(self.planner.own_refused) - self._own_limits_seen
        for kind in sorted(new):
            text = OWN_LIMIT_WARNINGS.get(kind, kind)
            LOG.warning("%s: %s", self.agent_id, text)
            self._warn(text)
        self._own_limits_seen |= new

    def _warn(self, text: str) -> None:
        self.warnings = [*self.warnings, text][-MAX_WARNINGS:]

    def _apply_events(self, now_s: float, estimate: VehicleEstimate | None) -> None:
        """Operator commands, the shape in force, the operator watchdog, touchdown."""
        for command in self.commands.due_commands(now_s):
            LOG.info("%s: operator command %s (#%d)", self.agent_id, command.command, command.seq)
            event = COMMAND_EVENTS.get(command.command)
            if event is not None:
                self.handle(event)
        self._apply_shape(now_s)
        self.handle(FAILSAFE_EVENTS[self.commands.failsafe_due(now_s)])
        if estimate is not None and estimate.landed:
            self.handle(Event.TOUCHDOWN)

    def _start_join(self, estimate: VehicleEstimate | None) -> None:
        """Plan the way from where the drones are to their slots (module doc), or hold with a
        warning when those paths cannot be made safe (`core.morph.refusal`)."""
        planner = self.planner
        safety = planner.safety
        goal_m = safety.morph.end_m if safety.morph is not None else planner.formation.base_m
        slots_m = core.vrb_positions(planner.eta, safety.current_base_m(planner.formation))
        positions_m = slots_m.copy()  # one not heard from (or unhealthy): taken at its slot
        for j, agent_id in enumerate(planner.ids):
            if agent_id == self.agent_id:
                if estimate is not None:
                    positions_m[j] = estimate.position_m
            elif agent_id in self._positions_m:
                positions_m[j] = self._positions_m[agent_id]
        away_m = np.hypot(*(positions_m - slots_m).T)
        if float(away_m[planner.index]) <= self._v_max_m_s * self._dt_s:
            return  # in its slot: a neighbour elsewhere is its own join's business
        start_m = core_morph.base_of_positions(planner.eta, positions_m)
        identity = tuple(range(planner.n))
        reason = safety.start_morph(start_m, goal_m, identity, seq=-1)
        if reason is None:
            if estimate is not None:  # the reference in force: where the drone is (guard)
                safety.in_force_m = np.array(estimate.position_m, dtype=np.float64, copy=True)
            self.joins += 1
            far = planner.ids[int(np.argmax(away_m))]
            LOG.info(
                "%s: planned join: own slot %.2f m away, farthest %s %.2f m",
                self.agent_id, float(away_m[planner.index]), far, float(away_m.max()),
            )
            return
        text = f"join refused: {reason}; holding"
        LOG.warning("%s: %s", self.agent_id, text)
        self._warn(text[:200])
        self.handle(Event.HOLD)

    def _apply_takeover(self, estimate: VehicleEstimate | None) -> None:
        """Enter `Mode.TAKEOVER` when the vehicle reports that its autopilot took over, and
        leave it when the vehicle follows the node again (`runtime.modes`)."""
        reason = self.vehicle.takeover()
        if reason is not None and self.takeover is None:
            self.takeovers += 1
            text = f"autopilot took over: {reason}; formation flight stopped for this drone"
            LOG.warning("%s: %s (mode %s)", self.agent_id, text, self.mode)
            self._warn(text[:200])
        elif reason is None and self.takeover is not None:
            LOG.warning("%s: the autopilot follows the agent again", self.agent_id)
            self._warn("takeover over: the vehicle follows the agent again (activate resumes)")
        self.takeover = reason
        if reason is not None and self.mode in TAKEN_OVER_FROM:
            self.handle(Event.TAKEOVER)
        elif reason is None and self.mode is Mode.TAKEOVER:
            if estimate is not None and estimate.landed:
                self.handle(Event.TOUCHDOWN)
            self.handle(Event.TAKEOVER_ENDED)

    def _hold_vehicle(self, why: str) -> None:
        """`vehicle.hold()`, except while its autopilot flies it on its own: a hover wherever
        the drone happens to be would override the autopilot's failsafe (`runtime.modes`)."""
        if self.vehicle.takeover() is not None:
            LOG.info("%s: no hold on %s: the autopilot flies the drone", self.agent_id, why)
            return
        self.vehicle.hold()

    def _apply_shape(self, now_s: float) -> None:
        """A new shape command in force starts a morph (every agent at the same instant, with
        the console's slot assignment, `runtime.safety`) or is refused with a reason."""
        command = self.commands.shape_command(now_s)
        if command is None or command.seq == self._shape_seq:
            return
        self._shape_seq = command.seq
        shape = command.shape
        if shape not in SHAPES:
            self.planner.safety.counters.shape_refused += 1
            self._warn(f"unknown shape {shape!r} refused")
            return
        goal = core.make_shape(shape, self.planner.n, self.config.swarm.spacing_m)  # type: ignore[arg-type]
        reason = self.planner.start_morph(goal, command.assignment, command.seq)
        if reason is None:
            self.shape = shape
            LOG.info("%s: shape -> %s (morph)", self.agent_id, shape)
        else:
            LOG.warning("%s: shape %s refused: %s", self.agent_id, shape, reason)
            self._warn(f"shape {shape} refused: {reason}")

    def handle(self, event: Event) -> bool:
        """Feed one event to the mode machine and act on it; False if the mode ignored it."""
        transition = step(self.mode, event)
        if transition is None:
            if self.mode is Mode.TAKEOVER and event in (Event.ACTIVATE, Event.RESUME, Event.HOLD):
                self._warn(
                    f"{event} ignored: the autopilot flies the drone ({self.takeover}); "
                    "takeoff resumes formation flight, land lands here"[:200]
                )
            return False
        if event in OPERATOR_FAILSAFE_SET:
            self.operator_failsafe = True
            failsafe = self.config.operator.failsafe
            self._warn(f"operator lost: failsafe {failsafe}")
            LOG.warning("%s: operator lost, failsafe %s", self.agent_id, failsafe)
        elif event in OPERATOR_FAILSAFE_CLEARED:
            self.operator_failsafe = False
        if transition.mode is not self.mode:
            LOG.info("%s: %s -> %s (%s)", self.agent_id, self.mode, transition.mode, event)
            self.mode = transition.mode
        if transition.action is VehicleAction.TAKEOFF:
            self.vehicle.takeoff(self._altitude_m)
        elif transition.action is VehicleAction.LAND:
            self.vehicle.land()
        elif transition.action is VehicleAction.HOLD:
            self._hold_vehicle(f"{event}")
        return True

    # ------------------------------------------------------------- messages
    def _publish_state(
        self,
        now_s: float,
        estimate: VehicleEstimate | None,
        output: TickOutput,
        covariance: FloatArray,
        reference_m: FloatArray | None = None,
        trusted: bool = True,
    ) -> None:
        """`reference_m`: what the vehicle is told (default: the planner's reference);
        `trusted`: the vehicle's Σ was used as reported (`FormationAgent.own_covariance`)."""
        reference = output.reference_m if reference_m is None else reference_m
        position = reference if estimate is None else estimate.position_m
        truth = self.vehicle.ground_truth_m()
        e = output.eta.tolist()
        r = [0.0] * 5 if output.result is None else output.result.feedforward_rate.tolist()
        diagnostics = None if output.result is None else output.result.diagnostics
        self._seq += 1
        self._state_mode = self.mode
        self.bus.publish(
            AgentState(
                sender_id=self.agent_id,
                seq=self._seq,
                # sent_time_s is the publish instant (state latency is measured from it);
                # tick_time_s the tick the copy was computed at: receivers extrapolate it as
                # computed for tick_time_s + Δt. Using the publish instant there would
                # under-lead every copy by the compute time, and the consensus term would then
                # drag the whole swarm behind the command.
                sent_time_s=self.clock.now_s(),
                tick_time_s=now_s,
                eta=(e[0], e[1], e[2], e[3], e[4]),
                position_m=(float(position[0]), float(position[1])),
                covariance_m2=(
                    float(covariance[0, 0]),
                    float(covariance[0, 1]),
                    float(covariance[1, 1]),
                ),
                radius_m=self._agent_cfg.radius_m,
                mode=self.mode.value,
                healthy=estimate is not None and estimate.healthy and trusted,
                airborne=estimate is not None and estimate.airborne,
                reference_m=(float(reference[0]), float(reference[1])),
                eta_rate=(r[0], r[1], r[2], r[3], r[4]),
                true_position_m=None if truth is None else (float(truth[0]), float(truth[1])),
                projection_acted=diagnostics is not None and bool(diagnostics.projection_acted),
                infeasible=(diagnostics is not None and bool(diagnostics.infeasible))
                or (output.safety is not None and output.safety.holding),
                position_valid=estimate is not None,
            )
        )

    def _publish_telemetry(
        self, now_s: float, estimate: VehicleEstimate | None, output: TickOutput
    ) -> None:
        diagnostics = output.result.diagnostics if output.result is not None else None
        margin = (
            float(np.min(diagnostics.margin_m))
            if diagnostics is not None and len(diagnostics.margin_m)
            else None
        )
        links: dict[str, dict[str, float]] = {}
        if self.links is not None:
            for name, counters in self.links.counters().items():
                src, _, dst = name.partition("->")
                if dst == self.agent_id:
                    links[src] = {k: float(v) for k, v in counters.items()}
        samples = min(self._latency_count, LATENCY_WINDOW)
        if samples:
            k50, k99 = samples // 2, min(samples - 1, int(0.99 * samples))
            ordered = np.partition(self._latencies_s[:samples], (k50, k99))
            links[STATE_LATENCY_KEY] = {
                "p50_s": float(ordered[k50]),
                "p99_s": float(ordered[k99]),
                "samples": float(samples),
            }
        vehicle_warnings = [str(w) for w in self.vehicle.warnings()][-MAX_VEHICLE_WARNINGS:]
        safety = output.safety
        tally = self.planner.safety.counters
        self._telemetry_seq += 1
        self.bus.publish(
            Telemetry(
                sender_id=self.agent_id,
                seq=self._telemetry_seq,
                sent_time_s=now_s,
                mode=self.mode.value,
                armed=estimate is not None and estimate.armed,
                airborne=estimate is not None and estimate.airborne,
                tick=self.stats.ticks,
                missed_ticks=self.stats.missed,
                tick_jitter_p99_s=self.stats.jitter_p99_s(),
                neighbours={
                    agent_id: NeighbourStatus(
                        alive=view.alive and not view.lost,
                        age_s=view.age_s,
                        stale=view.stale,
                        late=view.late,
                    )
                    for agent_id, view in output.neighbours.items()
                },
                links=links,
                min_margin_m=margin,
                constraint_active=bool(diagnostics is not None and diagnostics.active.any()),
                infeasible=bool(diagnostics is not None and diagnostics.infeasible),
                projection_acted=bool(diagnostics is not None and diagnostics.projection_acted),
                speed_limited=bool(diagnostics is not None and diagnostics.speed_limited),
                last_mode_seq_acked=self.commands.last_mode_seq,
                mode_seqs_acked=self.commands.acked_seqs,
                operator_failsafe=self.operator_failsafe,
                altitude_m=None if estimate is None else float(estimate.altitude_m),
                warnings=tuple(self.warnings + vehicle_warnings),
                rejected={
                    **self.bus.rejections.snapshot(),
                    **self.commands.refused,
                    **self.planner.own_refused,
                },
                holding=safety is not None and safety.holding,
                infeasible_reason=None if safety is None else safety.reason,
                infeasible_pairs=() if safety is None else safety.pairs,
                guard_acted=tally.guard_acted,
                guard_held=tally.guard_held,
                guard_neighbours=self._guard_neighbours,
                hold_ticks=tally.hold_ticks,
                shape_refused=tally.shape_refused,
                late_commands=self.commands.late_commands,
                morph_progress=None if safety is None else safety.morph_tau,
                neighbour_rejected=dict(self.planner.rejected),
                faults=self.faults,
                takeover=self.takeover,
                takeovers=self.takeovers,
            )
        )
