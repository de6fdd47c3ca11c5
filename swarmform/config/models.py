"""The configuration schema: one TOML file holds a swarm, its controller and maybe a scenario.

Every model forbids unknown keys, so a typo is an error rather than a silently ignored
setting. Cross-field rules that protect the method's guarantees live here:

- The consensus update must be a convex combination (`delay_robust_consensus`, the default):
  `η_i ← η_i + Δt·λ·Σ_j (η_j − η_i)` gives the own copy the weight `1 − Δt·λ·(N−1)`, so it
  needs `Δt·λ·(N−1) ≤ 1` (`Δt·λ ≤ 1` with `normalise_consensus`, the sum divided by the
  neighbours used). A discrete consensus whose own copy is current and whose weights are
  non-negative reaches agreement for any bounded delay of the neighbours' copies (Moreau 2005;
  Blondel et al. 2005; Münz, Papachristodoulou & Allgöwer 2010); with a negative self-weight
  (the paper's λ = 4 at N = 4: 1 − 1.2) it overshoots every tick and oscillates once copies
  arrive late (issue 9 item 4). `delay_robust_consensus = false` keeps the delay-free rule
  `Δt·λ·N < 2` (`Δt·λ·N/(N−1) < 2` normalised, ALGORITHM.md step 2), to fly the paper's gains.
- `consensus = "wmsr"` with F: the swarm size must satisfy `N ≥ 3F + 1` (`wmsr_f` docstring).
- `Δt ≤ 1`: the projection argument of eq. 36–42 (the new scale is a convex combination of
  two feasible points) needs it.
- covariances symmetric positive definite, ids unique, N ≥ 2, radii positive, base
  coordinates distinct (a pair sharing its base point can never be separated), obstacles
  not overlapping any drone's start position.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from swarmform.config.mavlink import MavlinkConfig
from swarmform.config.network import NetworkConfig
from swarmform.config.operator import OperatorConfig
from swarmform.config.security import SecurityConfig
from swarmform.core import centre_base, make_shape, vrb_positions, xi_from_p_coll
from swarmform.core.consensus import consensus_convexity_number

ETA_FIELDS = ("phi", "s_x", "s_y", "t_x", "t_y")
"""Names of the formation parameters η = (φ, s_x, s_y, t_x, t_y), in order."""

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Matrix2 = tuple[tuple[FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat]]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _check_spd(matrix: Matrix2, what: str) -> None:
    (xx, xy), (yx, yy) = matrix
    if abs(xy - yx) > 1e-12 * max(1.0, abs(xy), abs(yx)):
        raise ValueError(f"{what} must be symmetric, got {matrix}")
    if not (xx > 0.0 and yy > 0.0 and xx * yy - xy * xy > 0.0):
        raise ValueError(f"{what} must be positive definite, got {matrix}")


class CovarianceConfig(_Strict):
    """A 2x2 horizontal position covariance, given as an isotropic σ or a full matrix."""

    sigma_m: PositiveFloat | None = None
    covariance_m2: Matrix2 | None = None

    @model_validator(mode="after")
    def _one_of(self) -> CovarianceConfig:
        if (self.sigma_m is None) == (self.covariance_m2 is None):
            raise ValueError("give exactly one of sigma_m or covariance_m2")
        if self.covariance_m2 is not None:
            _check_spd(self.covariance_m2, "covariance_m2")
        return self

    def matrix(self) -> Matrix2:
        if self.covariance_m2 is not None:
            return self.covariance_m2
        assert self.sigma_m is not None
        variance_m2 = self.sigma_m**2
        return ((variance_m2, 0.0), (0.0, variance_m2))


class CovarianceStep(CovarianceConfig):
    """From `at_s` (seconds since start) on, the agent's estimate has this covariance."""

    at_s: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class AgentConfig(_Strict):
    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
    radius_m: PositiveFloat = 0.4
    vehicle: str = "sim://"
    covariance: CovarianceConfig = CovarianceConfig(sigma_m=0.1)
    covariance_schedule: tuple[CovarianceStep, ...] = ()
    mavlink: MavlinkConfig | None = None

    @model_validator(mode="after")
    def _schedule_sorted(self) -> AgentConfig:
        times_s = [step.at_s for step in self.covariance_schedule]
        if times_s != sorted(times_s):
            raise ValueError("covariance_schedule must be sorted by at_s")
        return self

    def covariance_at(self, t_s: float) -> Matrix2:
        """The scheduled covariance in force at `t_s` (the base value before the first step)."""
        current = self.covariance.matrix()
        for step in self.covariance_schedule:
            if t_s >= step.at_s:
                current = step.matrix()
        return current


class SwarmConfig(_Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] = "swarm"
    agents: tuple[AgentConfig, ...]
    shape: Literal["grid", "line", "circle", "triangle"] | None = "grid"
    coordinates: tuple[tuple[FiniteFloat, FiniteFloat], ...] | None = None
    spacing_m: PositiveFloat = 1.0
    initial_eta: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] = (
        0.0,
        10.0,
        10.0,
        0.0,
        0.0,
    )
    altitude_m: PositiveFloat = 1.3

    @model_validator(mode="after")
    def _check(self) -> SwarmConfig:
        if len(self.agents) < 2:
            raise ValueError(f"a formation needs at least 2 agents, got {len(self.agents)}")
        ids = [agent.id for agent in self.agents]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"agent ids must be unique, repeated: {duplicates}")
        if self.coordinates is not None:
            if len(self.coordinates) != len(self.agents):
                raise ValueError(
                    f"coordinates has {len(self.coordinates)} points for {len(self.agents)} agents"
                )
        elif self.shape is None:
            raise ValueError("give a shape or explicit coordinates")
        if self.initial_eta[1] <= 0.0 or self.initial_eta[2] <= 0.0:
            raise ValueError("initial_eta scales s_x and s_y must be positive")
        return self

    @property
    def agent_ids(self) -> tuple[str, ...]:
        return tuple(agent.id for agent in self.agents)

    def agent(self, agent_id: str) -> AgentConfig:
        for agent in self.agents:
            if agent.id == agent_id:
                return agent
        raise KeyError(f"no agent {agent_id!r} in swarm {self.name!r} (have {self.agent_ids})")


MIN_STATE_RATE_HZ = 2.0
"""Slowest `controller.state_rate_hz` accepted: neighbours extrapolate a copy of η over one
state period at least, and half a second of extrapolation is already a large prediction
error under an operator's step (the Σ inflation of `runtime.formation_agent` grows with it)."""

DEFAULT_STATE_RATE_HZ = 10.0
"""The state rate when `controller.state_rate_hz` is not given: every tick up to 10 Hz. Every
shipped configuration ticks at 10 Hz, so it sends every tick as before; a faster control loop
keeps 10 Hz states, which bench/scale.py measured at 20 Hz control as the difference between a
host that carries 16 agents and one that does not (N = 16 through one router: missed ticks
31.7 % → 2.8 %, state latency p50 20.8 → 3.7 ms; N = 8: p50 2.9 → 1.7 ms, CPU per agent
10.9 → 5.5 %; README "Scale"), while neighbours bridge one state period with the
feed-forward rate (the corridor still passes at 5 Hz states)."""


def default_state_rate_hz(rate_hz: float) -> float:
    """The state rate of a control loop at `rate_hz` that sets none: every tick up to
    `DEFAULT_STATE_RATE_HZ`."""
    return min(rate_hz, DEFAULT_STATE_RATE_HZ)


MIN_STATES_PER_STALE = 4
"""`runtime.stale_after_s` must span at least this many state periods, so the loss of a few
states in a row (a lossy link) is loss, not a neighbour gone stale (`RuntimeConfig`)."""


class ControllerConfig(_Strict):
    rate_hz: PositiveFloat = 10.0
    state_rate_hz: PositiveFloat | None = None
    """How often an agent publishes its AgentState (and on every mode change); None: every
    tick up to `DEFAULT_STATE_RATE_HZ`. A slower state rate cuts the all-to-all load,
    N·(N−1)·rate samples/s, which decides how large a swarm a router or a host carries; the
    neighbours bring each copy to their now with its feed-forward rate (eq. 42, `max_lead_s`).
    Between `MIN_STATE_RATE_HZ` and `rate_hz`."""
    consensus_gain: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 4.0
    normalise_consensus: bool = True
    """Divide the consensus sum by the number of neighbours used (λ/|used| Σ): the rule for a
    convex update is then `Δt·λ ≤ 1` whatever N (module doc)."""
    delay_robust_consensus: bool = True
    """Require a convex consensus update (module doc); False accepts the delay-free rule."""
    consensus: Literal["linear", "wmsr"] = "linear"
    """"wmsr": per component, the up to F neighbour values above and the up to F below the
    own value are left out before the update (W-MSR, LeBlanc et al., IEEE JSAC 2013)."""
    wmsr_f: Annotated[int, Field(ge=0)] = 1
    """F, how many misbehaving members `consensus = "wmsr"` tolerates. The swarm is a complete
    graph. A member publishes one state on its own key to everyone (the malicious model), for
    which W-MSR needs the graph (F+1, F+1)-robust: K_N is iff N ≥ 2F + 1. But receivers tick
    at their own phases and read the newest sample, so a member publishing faster than the
    tick rate can show different receivers different values: it can equivocate, as in the
    Byzantine model, which needs the normal members' graph K_{N−F} (F+1)-robust, i.e.
    N ≥ 3F + 1. The configuration check requires N ≥ 3F + 1."""
    v_max_m_s: PositiveFloat = 2.0
    p_coll: Annotated[float, Field(gt=0.0, lt=0.5)] | None = 1.5e-3
    xi: PositiveFloat | None = None
    clearance_m: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 3.0
    obstacle_clearance_m: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 0.5
    rho0_m: PositiveFloat = 5.0
    apf_gain: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 100.0
    constraint_set: Literal["own", "all"] = "all"
    repulsion_set: Literal["own", "all"] = "all"
    projection: Literal["exact", "piqp"] = "exact"
    discrepancy_margin: bool = False

    @model_validator(mode="after")
    def _check(self) -> ControllerConfig:
        if self.dt_s > 1.0:
            raise ValueError(f"Δt = 1/rate_hz = {self.dt_s:g} s must be ≤ 1 s (eq. 42)")
        if self.xi is not None and self.p_coll is not None and "p_coll" in self.model_fields_set:
            raise ValueError("give p_coll or xi, not both")
        if self.state_rate_hz is not None and not (
            MIN_STATE_RATE_HZ <= self.state_rate_hz <= self.rate_hz
        ):
            raise ValueError(
                f"controller.state_rate_hz = {self.state_rate_hz:g} must be between "
                f"{MIN_STATE_RATE_HZ:g} Hz and rate_hz = {self.rate_hz:g} (a state is sent at "
                "most once per tick; neighbours extrapolate over a state period)"
            )
        return self

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def resolved_state_rate_hz(self) -> float:
        """`state_rate_hz`, else every tick up to `DEFAULT_STATE_RATE_HZ`."""
        if self.state_rate_hz is not None:
            return self.state_rate_hz
        return default_state_rate_hz(self.rate_hz)

    @property
    def state_period_s(self) -> float:
        """Time between two AgentStates of one agent (1 / `resolved_state_rate_hz`)."""
        return 1.0 / self.resolved_state_rate_hz

    @property
    def state_every_tick(self) -> bool:
        return self.resolved_state_rate_hz >= self.rate_hz

    @property
    def resolved_xi(self) -> float:
        """ξ = Φ⁻¹(1 − p_coll), or the configured ξ (eq. 18)."""
        if self.xi is not None:
            return self.xi
        assert self.p_coll is not None
        return xi_from_p_coll(self.p_coll)


def _lambda_max(matrix: Matrix2) -> float:
    (xx, xy), (_, yy) = matrix
    return 0.5 * (xx + yy) + math.hypot(0.5 * (xx - yy), xy)


def _check_consensus(c: ControllerConfig, n: int) -> None:
    """The consensus rules of the module doc, with the rule and the ways out in the error."""
    dt, lam = c.dt_s, c.consensus_gain
    if c.consensus == "wmsr" and n < 3 * c.wmsr_f + 1:
        raise ValueError(
            f'controller: consensus = "wmsr" with wmsr_f = {c.wmsr_f} needs N ≥ 3F + 1 = '
            f"{3 * c.wmsr_f + 1} members, the swarm has {n}: W-MSR leaves out up to F values "
            "above and F below the own one, and a member that can show different receivers "
            "different values (publishing faster than they tick) is tolerated only while the "
            "others keep F + 1 honest values on each side (wmsr_f docstring). Lower wmsr_f or "
            "add members"
        )
    if not c.delay_robust_consensus:
        effective_n = n / (n - 1) if c.normalise_consensus else float(n)
        product = dt * lam * effective_n
        if product >= 2.0:
            limit = "Δt·λ·N/(N−1)" if c.normalise_consensus else "Δt·λ·N"
            raise ValueError(
                f"controller: {limit} = {dt:g}·{lam:g}·{effective_n:g} = "
                f"{product:.3g} must be < 2 for all-to-all consensus to be stable "
                "(lower consensus_gain, raise rate_hz, or set normalise_consensus = true)"
            )
        return
    # W-MSR's convergence needs every kept weight, the own one included, bounded away from 0.
    strict = c.consensus == "wmsr"
    product = consensus_convexity_number(dt, lam, n, c.normalise_consensus)
    bound = 1.0
    if c.normalise_consensus:
        limit = "Δt·λ"
        fix = f"lower consensus_gain below {1.0 / dt:g} or raise rate_hz"
    else:
        limit = "Δt·λ·(N−1)"
        fix = (
            f"lower consensus_gain to {1.0 / (dt * (n - 1)):.3g} or less, raise rate_hz, "
            "or set normalise_consensus = true (rule Δt·λ ≤ 1)"
        )
    if product > bound or (strict and product >= bound):
        relation = "< 1 (W-MSR needs a positive self-weight)" if strict else "≤ 1"
        raise ValueError(
            f"controller: {limit} = {product:.3g} must be {relation}: the consensus update "
            "η_i ← η_i + Δt·λ·Σ_j (η_j − η_i) is then a convex combination of the own copy "
            f"(self-weight 1 − {limit} ≥ 0) and the neighbours' copies, which reaches "
            "agreement for any bounded delay of the neighbours' copies (Moreau 2005; Blondel "
            "et al. 2005; Münz et al. 2010); with a negative self-weight every tick overshoots "
            f"and late copies make the swarm oscillate. {fix[0].upper()}{fix[1:]}; or set "
            "delay_robust_consensus = false to fly such gains under the delay-free rule "
            "Δt·λ·N < 2"
        )


class ObstacleConfig(_Strict):
    x_m: FiniteFloat
    y_m: FiniteFloat
    radius_m: PositiveFloat


class ObstacleRowConfig(_Strict):
    """A straight row of equal cylinders, e.g. one wall of the paper's corridor."""

    start_m: tuple[FiniteFloat, FiniteFloat]
    end_m: tuple[FiniteFloat, FiniteFloat]
    count: Annotated[int, Field(ge=1)]
    radius_m: PositiveFloat

    def expand(self) -> tuple[ObstacleConfig, ...]:
        if self.count == 1:
            return (
                ObstacleConfig(x_m=self.start_m[0], y_m=self.start_m[1], radius_m=self.radius_m),
            )
        out = []
        for k in range(self.count):
            frac = k / (self.count - 1)
            out.append(
                ObstacleConfig(
                    x_m=self.start_m[0] + frac * (self.end_m[0] - self.start_m[0]),
                    y_m=self.start_m[1] + frac * (self.end_m[1] - self.start_m[1]),
                    radius_m=self.radius_m,
                )
            )
        return tuple(out)


class RateSetting(_Strict):
    """A commanded parameter rate (φ̇ rad/s, ṡ_x, ṡ_y 1/s, ṫ_x, ṫ_y m/s); omitted entries are 0."""

    phi: FiniteFloat = 0.0
    s_x: FiniteFloat = 0.0
    s_y: FiniteFloat = 0.0
    t_x: FiniteFloat = 0.0
    t_y: FiniteFloat = 0.0

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.phi, self.s_x, self.s_y, self.t_x, self.t_y)


ScenarioCommand = Literal[
    "activate",
    "takeoff",
    "land",
    "hold",
    "resume",
    "shape",
    "estop",
    "next_shape",
    "previous_shape",
]
"""What a script step may command."""


class ScriptStep(_Strict):
    """One line of an operator script: at `at_s`, send `command` and/or start holding `rate`.

    The one schema for scripts everywhere: `[[scenario.step]]` in a config, `[[step]]` in an
    operator script file, the console's recordings. `deadman = false` with a rate means the
    operator let go of the enable button (agents then apply zero).
    """

    at_s: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    command: ScenarioCommand | None = None
    shape: Literal["grid", "line", "circle", "triangle"] | None = None
    rate: RateSetting | None = None
    deadman: bool = True

    @model_validator(mode="after")
    def _check(self) -> ScriptStep:
        if self.command is None and self.rate is None:
            raise ValueError("a script step needs a command, a rate, or both")
        if (self.command == "shape") != (self.shape is not None):
            raise ValueError("command = 'shape' goes with shape = NAME, and only then")
        return self


class GoalConfig(_Strict):
    """When the scenario counts as passed: every drone's true position beyond a line."""

    beyond_y_m: FiniteFloat | None = None
    beyond_x_m: FiniteFloat | None = None


class ScenarioConfig(_Strict):
    duration_s: PositiveFloat = 60.0
    step: tuple[ScriptStep, ...] = ()
    goal: GoalConfig = GoalConfig()
    end_when_passed: bool = False

    @model_validator(mode="after")
    def _sorted(self) -> ScenarioConfig:
        times_s = [s.at_s for s in self.step]
        if times_s != sorted(times_s):
            raise ValueError("scenario.step entries must be sorted by at_s")
        return self


class SimConfig(_Strict):
    """The built-in vehicle model: first-order position tracking, speed-limited."""

    seed: int = 0
    vehicle_speed_max_m_s: PositiveFloat = 4.0
    tracking_time_constant_s: PositiveFloat = 0.3
    estimate_noise: bool = True


class NeighbourLimits(_Strict):
    """What an agent accepts from a neighbour's state (`runtime.formation_agent`): every state
    outside these limits is dropped (or, for Σ, marks the neighbour unhealthy) and counted by
    reason in `Telemetry.neighbour_rejected`."""

    max_sigma_m: PositiveFloat | None = None
    """A neighbour whose reported √λ_max(Σ) exceeds this is unhealthy: it leaves the pair
    constraints and is avoided as an obstacle of capped size (ξ·max_sigma_m), never one
    inflated by whatever Σ it sent. None: `max_sigma_factor` × the largest σ configured for
    that agent (its covariance and schedule; for a MAVLink vehicle at least its
    `unknown_position_sigma_m`)."""
    max_sigma_factor: Annotated[float, Field(ge=1.0, allow_inf_nan=False)] = 5.0
    scale_range: tuple[FiniteFloat, FiniteFloat] = (0.0, 1000.0)
    """Accepted (min, max) of s_x and s_y."""
    translation_max_m: PositiveFloat = 10_000.0
    """Accepted |t_x| and |t_y|."""
    speed_margin: Annotated[float, Field(ge=1.0, allow_inf_nan=False)] = 1.5
    """A new copy of η may move the sender's own slot at most speed_margin·v_max·elapsed +
    jump_slack_m since its previous copy (its speed limit, eqs. 39–40, with room for the
    curvature the linearised limit does not see); elapsed is the sender's tick time
    difference, but never more than the arrival time difference + future_margin_s."""
    jump_slack_m: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 0.05
    future_margin_s: PositiveFloat = 0.5
    """How far a state's time may run ahead. Checkable without shared clocks: the sender's
    clock must not advance faster than real time between its messages (receive − sent offset
    may not fall more than this below its minimum over the last 10 s: jitter stays well
    inside). With `neighbour_age_from = "sent"` (shared or synchronised clocks assumed) also:
    a state sent more than this after the receiver's now."""


class RuntimeConfig(_Strict):
    """Agent-process behaviour around the core step."""

    stale_after_s: PositiveFloat = 1.0
    """A neighbour from which no new state arrived for this long is stale (module doc of
    `runtime.formation_agent`: late but flowing data are not stale). At 10 Hz that is 10
    states lost in a row, which a link losing 30 % of them does with probability 6e-6: a
    shorter gap is loss, not a neighbour gone (0.5 s made every loss burst of 5 a stale
    neighbour, whose inflated Σ pushed the scale out and the copies apart, issue 9 item 4)."""
    neighbour_age_from: Literal["sent", "received"] = "sent"
    """How old a neighbour's state is: from its send time (the sender's clock; right when the
    processes share a host's monotonic clock or clocks are synchronised) or from its arrival
    (no clock assumption, but blind to transport delay)."""
    lost_after_s: PositiveFloat = 1.5
    """A neighbour silent this long no longer follows the formation (becomes an obstacle)."""
    telemetry_rate_hz: PositiveFloat = 2.0
    autostart: bool = False
    late_inflation: Literal["prediction", "reachable"] = "prediction"
    """How a late but flowing neighbour's Σ grows with its data age: by a bound on the error of
    the feed-forward prediction ("prediction", `runtime.formation_agent`), or by how far it
    could have moved (v_max·age)² ("reachable", which also classes data older than
    stale_after_s as stale, as before issue 9)."""
    max_lead_s: PositiveFloat = 1.0
    """A neighbour's copy of η is extrapolated by its feed-forward rate over at most this."""
    neighbour_limits: NeighbourLimits = NeighbourLimits()
    fault_failsafe: Literal["hold", "land"] = "land"
    """What follows a fault (an exception in the tick or the vehicle I/O): the vehicle is held
    at once, then this."""
    operator_seq_margin_s: PositiveFloat = 60.0
    """Operator sequence numbers count from the console's wall-clock milliseconds: one beyond
    the agent's wall clock plus this margin (clock differences between hosts) is refused."""

    @model_validator(mode="after")
    def _check(self) -> RuntimeConfig:
        low, high = self.neighbour_limits.scale_range
        if not low < high:
            raise ValueError(f"runtime.neighbour_limits.scale_range {low:g}..{high:g} is empty")
        return self


class SwarmformConfig(_Strict):
    swarm: SwarmConfig
    controller: ControllerConfig = ControllerConfig()
    obstacles: tuple[ObstacleConfig, ...] = ()
    obstacle_rows: tuple[ObstacleRowConfig, ...] = ()
    scenario: ScenarioConfig | None = None
    sim: SimConfig = SimConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    network: NetworkConfig = NetworkConfig()
    operator: OperatorConfig = OperatorConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    security: SecurityConfig = SecurityConfig()

    @model_validator(mode="after")
    def _check(self) -> SwarmformConfig:
        n = len(self.swarm.agents)
        _check_consensus(self.controller, n)
        period_s = self.controller.state_period_s
        # Only a state rate below the tick rate is checked: configurations that send every
        # tick keep the rules they always had.
        slower = not self.controller.state_every_tick
        if slower and self.runtime.stale_after_s < MIN_STATES_PER_STALE * period_s:
            raise ValueError(
                f"runtime.stale_after_s = {self.runtime.stale_after_s:g} s spans fewer than "
                f"{MIN_STATES_PER_STALE} state periods ({period_s:g} s at the state rate): a "
                "few lost states would make a neighbour stale; raise stale_after_s or "
                "controller.state_rate_hz"
            )
        if slower and self.runtime.max_lead_s < period_s:
            raise ValueError(
                f"runtime.max_lead_s = {self.runtime.max_lead_s:g} s is shorter than a state "
                f"period ({period_s:g} s): neighbours could not extrapolate a copy to the next"
            )
        limits = self.runtime.neighbour_limits
        eta = self.swarm.initial_eta
        if not all(limits.scale_range[0] <= s <= limits.scale_range[1] for s in eta[1:3]):
            raise ValueError(
                f"swarm.initial_eta scales {eta[1]:g}, {eta[2]:g} are outside "
                f"runtime.neighbour_limits.scale_range {limits.scale_range}"
            )
        if max(abs(eta[3]), abs(eta[4])) > limits.translation_max_m:
            raise ValueError(
                "swarm.initial_eta translation is beyond runtime.neighbour_limits."
                f"translation_max_m = {limits.translation_max_m:g}"
            )
        base = self.base_configuration()
        for a in range(n):
            for b in range(a + 1, n):
                if float(np.hypot(*(base[a] - base[b]))) < 1e-9:
                    raise ValueError(
                        f"swarm: agents {self.swarm.agents[a].id} and {self.swarm.agents[b].id} "
                        "share a base coordinate; they could never be separated"
                    )
        starts = self.start_positions_m()
        for obstacle in self.all_obstacles():
            for agent, start in zip(self.swarm.agents, starts, strict=True):
                gap_m = math.hypot(start[0] - obstacle.x_m, start[1] - obstacle.y_m)
                if gap_m <= obstacle.radius_m + agent.radius_m:
                    raise ValueError(
                        f"obstacles: the obstacle at ({obstacle.x_m:g}, {obstacle.y_m:g}) "
                        f"r={obstacle.radius_m:g} overlaps {agent.id}'s start position "
                        f"({start[0]:.3g}, {start[1]:.3g})"
                    )
        return self

    def max_sigma_m(self, agent_id: str) -> float:
        """The largest √λ_max(Σ) accepted from `agent_id` (`NeighbourLimits.max_sigma_m`)."""
        limits = self.runtime.neighbour_limits
        if limits.max_sigma_m is not None:
            return limits.max_sigma_m
        agent = self.swarm.agent(agent_id)
        sigmas_m = [
            math.sqrt(_lambda_max(c.matrix()))
            for c in (agent.covariance, *agent.covariance_schedule)
        ]
        if agent.vehicle.split(":", 1)[0] != "sim":
            mavlink = agent.mavlink if agent.mavlink is not None else self.mavlink
            sigmas_m.append(mavlink.unknown_position_sigma_m)
        return limits.max_sigma_factor * max(sigmas_m)

    def base_configuration(self) -> NDArray[np.float64]:
        """The centred base configuration c_1..c_N (eq. 6), in agent order."""
        if self.swarm.coordinates is not None:
            return centre_base(np.asarray(self.swarm.coordinates, dtype=np.float64))
        assert self.swarm.shape is not None
        return make_shape(self.swarm.shape, len(self.swarm.agents), self.swarm.spacing_m)

    def start_positions_m(self) -> NDArray[np.float64]:
        """Where the drones start, (N,2) in agent order: the VRB positions (eq. 2) of the
        base configuration under the initial η."""
        eta = np.asarray(self.swarm.initial_eta, dtype=np.float64)
        return vrb_positions(eta, self.base_configuration())

    def all_obstacles(self) -> tuple[ObstacleConfig, ...]:
        rows = tuple(o for row in self.obstacle_rows for o in row.expand())
        return self.obstacles + rows
