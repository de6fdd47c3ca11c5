"""One drone's formation planner around `core.step`: neighbour bookkeeping, staleness, inputs.

This is the part of an agent that has no I/O, so the in-process simulator and the
agent process run exactly the same logic. The caller feeds it neighbour states as they
arrive and asks for one `tick()` per control period with the current time; nothing here
reads a clock.

Neighbour data are checked where they arrive (`on_neighbour_state`), with the limits of
`runtime.neighbour_limits`; what is refused is counted by reason (`rejected`, published as
`Telemetry.neighbour_rejected`), never dropped silently:

- sequence: a repeated seq is a `duplicate`, a lower one while the stream flows
  `out_of_order`; once the stream is stale a lower seq is a restarted sender (its process
  counts again) if its time is newer, a `replayed` message if not. A fresh stream whose time
  goes backwards is `clock_backwards`.
- time (`future_time`): the sender's clock must not run ahead of real time between its
  messages (its receive − sent offset may not fall more than `future_margin_s` below its
  slowly relaxing minimum; checkable without synchronised clocks) and, when ages are taken
  from send times (`neighbour_age_from = "sent"`: shared or synchronised clocks), no state may
  be sent more than `future_margin_s` after the receiver's now.
- values: s_x, s_y outside `scale_range` (`scale_range`), |t| beyond `translation_max_m`
  (`translation_range`), and a copy whose own slot moved further than the sender's speed
  limit allows since its previous copy (`eta_jump`, `NeighbourLimits.speed_margin`).
- Σ: √λ_max beyond the neighbour's `max_sigma_m` (`SwarmformConfig.max_sigma_m`) is not
  refused but makes it unhealthy, with Σ scaled down to that cap (`sigma_cap`): an obstacle of
  bounded size instead of the 3e6 m one a covariance of 1e12 would make.

Neighbour data age. For each neighbour j, `arrival_age = now − arrival of its newest state`
and `data_age = now − its send time` (or the arrival, see `neighbour_age_from`):

- flowing (`arrival_age ≤ stale_after_s`): η_j enters the consensus sum (eq. 10), brought to
  now with its feed-forward rate (up to `max_lead_s`), and Σ_j the chance constraints
  (eqs. 25–27). Data that are late but flowing (in order, with a steady age: a slow link)
  stay in consensus — the update is a convex combination, which tolerates any bounded delay
  (`core.consensus`) — and Σ_j grows by a bound on the prediction error,
  `(min(v_max·data_age, ρ_j·lead))²·I`, with ρ_j the root mean square of the recent error
  rates of that prediction, measured at each new state of j (how far its slot lies from where
  the previous copy, extrapolated, put it, per second of extrapolation; an exponential mean
  over `PREDICTION_MEMORY_S`): the prediction error's own spread enters Σ as a variance, as
  an innovation covariance would. (Its largest recent value instead fed back: a projection
  that acted made large innovations, whose inflation made the projection act again.)
- stale (`arrival_age > stale_after_s`, no new data): it leaves the consensus sum; its chance
  constraints stay with Σ_j inflated further, by how far it could have moved since its data
  stopped flowing (the prediction bound above plus `v_max·(arrival_age − stale_after_s)`), so
  stale data make the constraint stricter, never looser (ALGORITHM.md defect 5), without the
  jump an inflation by `v_max·data_age` makes the moment a short loss burst turns data stale.
- lost (liveliness gone, `arrival_age > lost_after_s`, or it reports itself unhealthy): it no
  longer follows the formation, so it leaves the pair constraints and becomes an uncertain
  circular obstacle at its last known position, enlarged by `ξ√λ_max(Σ_j)` and by its reach
  since, `v_max·data_age` (capped at `LOST_INFLATION_CAP_S`): a hard bound, added to the radius.
- never heard from: like lost, at its configured start position.

`runtime.late_inflation = "reachable"` restores the earlier rule (stale and lost by data age,
every stale copy inflated by v_max·age), for comparison.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from swarmform import core
from swarmform.config.models import RuntimeConfig, SwarmformConfig
from swarmform.core import chance as core_chance
from swarmform.core import guard as core_guard
from swarmform.core import real as core_real
from swarmform.runtime.safety import PlannerSafety, SafetyReport, guard_neighbours

FloatArray = NDArray[np.float64]

LOST_INFLATION_CAP_S = 5.0
"""A lost neighbour's obstacle stops growing after this long: it is not following anyone."""

PREDICTION_MEMORY_S = 5.0
"""How long a large feed-forward prediction error of a neighbour is remembered (it decays by
e over this time), so one operator step costs margin for a few seconds, not for ever."""

OFFSET_RELAX_S_PER_S = 0.01
"""How fast a neighbour's reference clock offset (its minimum receive − sent) may rise: far
above host clock drift (~1e-5), far below the jitter the future-time check must tolerate."""

REJECT_REASONS = (
    "duplicate",
    "out_of_order",
    "replayed",
    "clock_backwards",
    "future_time",
    "scale_range",
    "translation_range",
    "eta_jump",
    "sigma_cap",
)
"""Every reason `FormationAgent.rejected` counts (`sigma_cap` marks, the others drop)."""

OWN_SIGMA_REASONS = ("own_sigma_invalid", "own_sigma_cap")
"""Every reason `FormationAgent.own_refused` counts (`FormationAgent.own_covariance`)."""


def _lambda_max(covariance_m2: FloatArray) -> float:
    """Largest eigenvalue of a symmetric 2x2 covariance (eq. 45's λ_max)."""
    xx, xy, yx, yy = covariance_m2.ravel().tolist()
    return core_chance.lambda_max_scalar(xx, 0.5 * (xy + yx), yy)


def _onto_cap(xx: float, off: float, yy: float, var_m2: float, cap_m2: float) -> list[float]:
    """``[[xx, off], [off, yy]]``, whose λ_max ``var_m2`` exceeds ``cap_m2``, scaled onto the
    cap, as entries (xx, xy, yx, yy) (module doc, "Σ"). Each entry / λ_max is at most 1 in size:
    no overflow and no underflow of a shrink factor; when λ_max itself overflowed (entries near
    the float limit, which the codec accepts) only the size is known: ``cap_m2 I``."""
    if not math.isfinite(var_m2):
        return [cap_m2, 0.0, 0.0, cap_m2]
    xy = off / var_m2 * cap_m2
    return [xx / var_m2 * cap_m2, xy, xy, yy / var_m2 * cap_m2]


def _entries(covariance_m2: FloatArray | Sequence[Sequence[float]]) -> list[float]:
    """A 2x2 covariance's entries (xx, xy, yx, yy) as floats, without building an array of
    a message's nested tuples (the receive path runs N - 1 times a tick)."""
    if isinstance(covariance_m2, np.ndarray):
        return core_real.floats(covariance_m2.ravel())
    (xx, xy), (yx, yy) = covariance_m2
    return [float(xx), float(xy), float(yx), float(yy)]


SMALL_QUERIES = 16
"""Up to this many start times `CommandHistory.change` answers one by one on floats (the
history's arrays are rebuilt after every appended tick: worth it only for many queries)."""


MAX_ANSWERS = 256
"""Bound on `CommandHistory`'s remembered answers between two ticks (arrival times differ
per message in a process)."""


class CommandHistory:
    """The operator rates this agent applied at its recent ticks, to correct the feed-forward
    extrapolation of a neighbour's copy for command changes since that copy was computed.

    Every agent applies the same operator stream, so a copy of η computed at t_j and
    extrapolated with its feed-forward rate misses exactly the change of the command after
    t_j: `∫_{t_j}^{now} (cmd(t) − cmd(t_j)) dt`, which this history integrates (the command
    piecewise constant between ticks). Without it, a stop makes every agent pull the others'
    copies on along the old command for one delay, and a start drags them behind.
    """

    def __init__(self, span_s: float) -> None:
        self._span_s = span_s
        self._times_s: list[float] = []
        # Python floats: a neighbour's state asks for one time, and numpy's per-call overhead
        # on five numbers is most of such a query.
        self._rates: list[list[float]] = []
        self._integrals: list[list[float]] = []  # ∫ cmd from the first entry to each entry
        self._arrays: tuple[FloatArray, FloatArray, FloatArray] | None = None
        # `_at_one` answers by time until the next append: the states of one tick's inbox
        # share their arrival (and previous arrival) times
        self._answers: dict[float, tuple[list[float], list[float]]] = {}

    def append(self, t_s: float, rate: FloatArray) -> None:
        if self._times_s and t_s <= self._times_s[-1]:
            return
        self._arrays = None
        self._answers.clear()
        if self._times_s:
            step_s = t_s - self._times_s[-1]
            self._integrals.append(
                [i + step_s * r for i, r in zip(self._integrals[-1], self._rates[-1], strict=True)]
            )
        else:
            self._integrals.append([0.0] * 5)
        self._times_s.append(t_s)
        self._rates.append(core_real.floats(np.asarray(rate, dtype=np.float64).reshape(5)))
        while len(self._times_s) > 2 and self._times_s[1] < t_s - self._span_s:
            del self._times_s[0], self._rates[0], self._integrals[0]

    def _at(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(∫ cmd up to t, cmd(t)) for each t (clamped to the history)."""
        if self._arrays is None:  # one conversion per appended tick, not per query
            self._arrays = (
                np.asarray(self._times_s),
                np.asarray(self._rates),
                np.asarray(self._integrals),
            )
        times, all_rates, integrals = self._arrays
        # searchsorted gives 0..len, so only the lower end needs clamping
        k = np.maximum(np.searchsorted(times, t_s, side="right") - 1, 0)
        rates = all_rates[k]
        since_s = np.maximum(t_s - times[k], 0.0)[:, None]
        return integrals[k] + since_s * rates, rates

    def _at_one(self, t_s: float) -> tuple[list[float], list[float]]:
        """`_at` for one time."""
        answer = self._answers.get(t_s)
        if answer is None:
            times = self._times_s
            k = max(bisect.bisect_right(times, t_s) - 1, 0)
            since_s = max(t_s - times[k], 0.0)
            rates = self._rates[k]
            integral = [i + since_s * r for i, r in zip(self._integrals[k], rates, strict=True)]
            answer = self._answers[t_s] = (integral, rates)
            if len(self._answers) > MAX_ANSWERS:
                self._answers.clear()
        return answer

    def change(self, from_s: FloatArray, to_s: float) -> FloatArray:
        """(M,5) `∫_{from}^{to} (cmd(t) − cmd(from)) dt` for each of the M start times."""
        if not self._times_s:
            return np.zeros((len(from_s), 5))
        if len(from_s) <= SMALL_QUERIES:
            return np.array([self.change_one(t_s, to_s) for t_s in np.asarray(from_s).tolist()])
        start = np.minimum(np.asarray(from_s, dtype=np.float64), to_s)
        i_from, c_from = self._at(start)
        i_to = np.array(self._at_one(to_s)[0])
        out: FloatArray = i_to - i_from - (to_s - start)[:, None] * c_from
        return out

    def change_one(self, from_s: float, to_s: float) -> list[float]:
        """`change` for one start time: 5 floats."""
        if not self._times_s:
            return [0.0] * 5
        start = min(from_s, to_s)
        i_from, c_from = self._at_one(start)
        i_to, _ = self._at_one(to_s)
        span_s = to_s - start
        return [a - b - span_s * c for a, b, c in zip(i_to, i_from, c_from, strict=True)]


class Freshness(NamedTuple):
    """How old a neighbour's data is taken to be (module doc), for agents and monitors alike."""

    stale: bool
    lost: bool


def freshness(
    runtime: RuntimeConfig,
    arrival_age_s: float,
    data_age_s: float,
    alive: bool = True,
    healthy: bool = True,
) -> Freshness:
    """Stale and lost by the silence since the newest state arrived (late but flowing data
    are neither); with `late_inflation = "reachable"` by the data age, as before issue 9."""
    silence_s = arrival_age_s if runtime.late_inflation == "prediction" else data_age_s
    lost_after_s = max(runtime.lost_after_s, runtime.stale_after_s)
    return Freshness(
        silence_s > runtime.stale_after_s,
        (not alive) or (not healthy) or silence_s > lost_after_s,
    )


class NeighbourView(NamedTuple):
    """What the agent made of one neighbour at one tick (for telemetry)."""

    age_s: float
    stale: bool
    lost: bool
    alive: bool
    late: bool = False
    """Flowing (not stale) but older than two control periods: consensus on a slow link."""


@dataclass(frozen=True)
class TickOutput:
    eta: FloatArray
    reference_m: FloatArray
    result: core.StepResult | None
    neighbours: dict[str, NeighbourView]
    moved: bool
    safety: SafetyReport | None = None


class FormationAgent:
    """The formation planner of one drone (ALGORITHM.md "One control step of robot i")."""

    def __init__(self, config: SwarmformConfig, agent_id: str) -> None:
        self.config = config
        self.agent_id = agent_id
        self.ids = config.swarm.agent_ids
        self.index = self.ids.index(agent_id)
        self._index_of = {other: j for j, other in enumerate(self.ids) if other != agent_id}
        self.n = len(self.ids)
        self.formation = core.Formation(
            config.base_configuration(),
            np.array([a.radius_m for a in config.swarm.agents], dtype=np.float64),
        )
        c = config.controller
        self.params = core.ControllerParams(
            dt_s=c.dt_s,
            consensus_gain=c.consensus_gain,
            normalise_consensus=c.normalise_consensus,
            v_max_m_s=c.v_max_m_s,
            xi=c.resolved_xi,
            clearance_m=c.clearance_m,
            obstacle_clearance_m=c.obstacle_clearance_m,
            rho0_m=c.rho0_m,
            apf_gain=c.apf_gain,
            constraint_set=c.constraint_set,
            projection=c.projection,
            discrepancy_margin=c.discrepancy_margin,
            repulsion_set=c.repulsion_set,
            consensus_trim_f=c.wmsr_f if c.consensus == "wmsr" else 0,
        )
        runtime = self.runtime = config.runtime
        self.stale_after_s = runtime.stale_after_s
        self.state_period_s = config.controller.state_period_s
        """How often neighbours send (≥ Δt): data older than two of these are late."""
        self.lost_after_s = max(runtime.lost_after_s, self.stale_after_s)
        self.age_from_sent = runtime.neighbour_age_from == "sent"
        self.by_prediction = runtime.late_inflation == "prediction"
        self.max_lead_s = runtime.max_lead_s
        self.limits = runtime.neighbour_limits
        self.rejected: dict[str, int] = {}
        """Neighbour states refused (or, `sigma_cap`, marked unhealthy) by reason."""
        self._max_var_m2 = [config.max_sigma_m(other) ** 2 for other in self.ids]
        self.own_refused: dict[str, int] = {}
        """The own vehicle's Σ replaced by its cap, by reason (`own_covariance`)."""
        self.eta: FloatArray = np.asarray(config.swarm.initial_eta, dtype=np.float64).copy()
        self._static_obstacles = np.array(
            [(o.x_m, o.y_m, o.radius_m) for o in config.all_obstacles()], dtype=np.float64
        ).reshape(-1, 3)
        self._default_cov = np.array(
            [np.asarray(a.covariance.matrix(), dtype=np.float64) for a in config.swarm.agents]
        )
        # The neighbour table, one row per agent (the own row unused): what each neighbour
        # last broadcast. Vectors in arrays the tick uses whole (a row not heard from holds the
        # configured Σ), flags and times as Python scalars the tick reads one by one.
        n = self.n
        self._nb_eta = np.zeros((n, 5))
        self._nb_eta_rate = np.zeros((n, 5))
        self._nb_cov = self._default_cov.copy()
        # what the guard reads of each neighbour, in its layout (core.guard.Neighbours): the
        # reference and position columns are the table's own views, Σ is written with them,
        # the age each tick
        self._nb_report = np.zeros((n, core_guard.COLUMNS))
        self._nb_report[:, core_guard.RADIUS] = self.formation.radii_m
        self._nb_reference = self._nb_report[:, core_guard.REFERENCE]
        self._nb_position = self._nb_report[:, core_guard.POSITION]
        self._heard = [False] * n
        self._nb_healthy = [True] * n
        self._nb_alive = [True] * n
        self._nb_seq = [0] * n
        self._nb_received_s = [0.0] * n
        self._nb_sent_s = [0.0] * n
        self._nb_offset_s = [0.0] * n  # relaxed minimum of received − sent (future check)
        self._nb_error_var = [0.0] * n  # ρ_j²: mean square prediction error rate, (m/s)²
        self._others = [j for j in range(n) if j != self.index]
        self._commands = CommandHistory(span_s=self.max_lead_s + 1.0)
        self._start_positions = core.vrb_positions(self.eta, self.formation.base_m)
        self._nb_reference[:] = self._start_positions
        self._started_at_s: float | None = None
        self.safety = PlannerSafety(self.ids, self.index, self.params, self.formation.radii_m)

    # ----------------------------------------------------------------- inputs
    def on_neighbour_state(
        self,
        agent_id: str,
        eta: FloatArray | Sequence[float],
        covariance_m2: FloatArray | Sequence[Sequence[float]],
        position_m: FloatArray | Sequence[float],
        healthy: bool,
        seq: int,
        received_at_s: float,
        sent_at_s: float | None = None,
        eta_rate: FloatArray | Sequence[float] | None = None,
        reference_m: FloatArray | Sequence[float] | None = None,
    ) -> bool:
        """Check and store a neighbour's broadcast (module doc); False if it was refused."""
        j = self._index_of.get(agent_id)
        if j is None:
            return False
        sent_s = received_at_s if sent_at_s is None else sent_at_s
        offset_s = received_at_s - sent_s
        heard = self._heard[j]
        flowing = heard and received_at_s - self._nb_received_s[j] <= self.stale_after_s
        if heard and seq <= self._nb_seq[j]:
            if flowing:
                return self._reject("duplicate" if seq == self._nb_seq[j] else "out_of_order")
            if sent_s <= self._nb_sent_s[j]:
                return self._reject("replayed")
        if flowing and sent_s < self._nb_sent_s[j]:
            return self._reject("clock_backwards")
        margin_s = self.limits.future_margin_s
        if self.age_from_sent and sent_s > received_at_s + margin_s:
            return self._reject("future_time")
        if flowing and offset_s < self._nb_offset_s[j] - margin_s:
            return self._reject("future_time")
        e = core_real.floats(eta)
        low, high = self.limits.scale_range
        if not (low <= e[1] <= high and low <= e[2] <= high):
            return self._reject("scale_range")
        t_max = self.limits.translation_max_m
        if abs(e[3]) > t_max or abs(e[4]) > t_max:
            return self._reject("translation_range")
        cx, cy = self.formation.base_m[j].tolist()
        slot_m = core.vrb_xy(e, cx, cy)
        if flowing:
            # Its own slot moves at most v_max (eqs. 39–40); its time may not run faster than
            # ours, so the elapsed time is bounded by the arrival times as well.
            elapsed_s = min(
                sent_s - self._nb_sent_s[j],
                received_at_s - self._nb_received_s[j] + margin_s,
            )
            eta_prev = self._nb_eta[j].tolist()
            previous_m = core.vrb_xy(eta_prev, cx, cy)
            reach_m = (
                self.limits.speed_margin * self.params.v_max_m_s * elapsed_s
                + self.limits.jump_slack_m
            )
            if math.dist(slot_m, previous_m) > reach_m:
                return self._reject("eta_jump")
            # How far the previous copy, extrapolated with its feed-forward rate, missed.
            span_s = sent_s - self._nb_sent_s[j]
            predicted = [
                p + span_s * r
                for p, r in zip(eta_prev, self._nb_eta_rate[j].tolist(), strict=True)
            ]
            if self.by_prediction:
                # The command change between the two copies (send times on a shared clock,
                # else arrival times: `neighbour_age_from`).
                from_s, to_s = (
                    (self._nb_sent_s[j], sent_s)
                    if self.age_from_sent
                    else (self._nb_received_s[j], received_at_s)
                )
                change = self._commands.change_one(from_s, to_s)
                predicted = [p + c for p, c in zip(predicted, change, strict=True)]
            miss_m = math.dist(slot_m, core.vrb_xy(predicted, cx, cy))
            weight = 1.0 - math.exp(-(received_at_s - self._nb_received_s[j]) / PREDICTION_MEMORY_S)
            rate_m_s = miss_m / max(span_s, self.params.dt_s)
            self._nb_error_var[j] += weight * (rate_m_s * rate_m_s - self._nb_error_var[j])
            self._nb_offset_s[j] = min(
                offset_s,
                self._nb_offset_s[j]
                + OFFSET_RELAX_S_PER_S * (received_at_s - self._nb_received_s[j]),
            )
        else:
            self._nb_error_var[j] = 0.0
            self._nb_offset_s[j] = offset_s
        cov = _entries(covariance_m2)
        xx, xy, yx, yy = cov
        var_m2 = core_chance.lambda_max_scalar(xx, 0.5 * (xy + yx), yy)
        if var_m2 > self._max_var_m2[j]:
            self._reject("sigma_cap")
            cov = _onto_cap(xx, 0.5 * (xy + yx), yy, var_m2, self._max_var_m2[j])
            healthy = False
        self._nb_eta[j] = e
        self._nb_eta_rate[j] = 0.0 if eta_rate is None else eta_rate
        self._nb_cov[j] = (cov[0:2], cov[2:4])
        self._nb_report[j, core_guard.COVARIANCE] = cov
        self._nb_position[j] = position_m
        self._nb_reference[j] = position_m if reference_m is None else reference_m
        self._nb_healthy[j] = healthy
        self._nb_alive[j] = True
        self._nb_seq[j] = seq
        self._nb_received_s[j] = received_at_s
        self._nb_sent_s[j] = sent_s
        self._heard[j] = True
        return True

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return False

    def own_covariance(self, covariance_m2: FloatArray) -> tuple[FloatArray, bool]:
        """The own vehicle's Σ as this drone plans with it and broadcasts it, and whether it is
        its vehicle's: the neighbours' Σ rule (module doc) applied where the estimate enters.

        A Σ with a non-finite entry or that is not positive semi-definite says nothing (and
        eq. 21 would read λ_max(Σ_i + Σ_j) of it as 0, `core.chance.lambda_max`'s clamp: the
        uncertainty term of every pair of this drone silently dropped), so it is replaced by
        the cap, ``max_sigma_m² I`` (`own_sigma_invalid`); one whose
        √λ_max exceeds ``max_sigma_m`` is scaled down to it (`own_sigma_cap`), as every
        neighbour does on receipt. Either way the drone is not healthy: its neighbours avoid it
        as an obstacle of the capped size, the one it constrains itself with."""
        cap_m2 = self._max_var_m2[self.index]
        cov = covariance_m2
        try:
            xx, xy, yx, yy = _entries(cov)
        except (TypeError, ValueError):
            xx = xy = yx = yy = math.nan
        finite = all(math.isfinite(v) for v in (xx, xy, yx, yy))
        off = 0.5 * (xy + yx) if finite else math.nan
        if not finite or xx < 0.0 or yy < 0.0 or xx * yy < off * off:
            self.own_refused["own_sigma_invalid"] = self.own_refused.get("own_sigma_invalid", 0) + 1
            return cap_m2 * np.eye(2), False
        var_m2 = core_chance.lambda_max_scalar(xx, off, yy)
        if var_m2 <= cap_m2:
            return np.asarray(cov, dtype=np.float64), True
        self.own_refused["own_sigma_cap"] = self.own_refused.get("own_sigma_cap", 0) + 1
        return np.array(_onto_cap(xx, off, yy, var_m2, cap_m2)).reshape(2, 2), False

    def on_liveliness(self, agent_id: str, alive: bool) -> None:
        j = self._index_of.get(agent_id)
        if j is not None and self._heard[j]:
            self._nb_alive[j] = alive

    def set_shape(self, base_m: FloatArray) -> None:
        """Switch to a new (centred) base configuration at once (no morph); every agent must do
        it at the same time. Shape commands morph instead (`start_morph`)."""
        self.safety.morph = None
        self.formation = core.Formation(base_m, self.formation.radii_m)

    def start_morph(
        self, goal_m: FloatArray, assignment: Sequence[int] | None, seq: int
    ) -> str | None:
        """Morph from the base in force to the shape ``goal_m`` (slot order) under the
        console's slot ``assignment`` (`runtime.safety`); the refusal reason, or None."""
        current = self.safety.current_base_m(self.formation)
        return self.safety.start_morph(current, goal_m, assignment, seq)

    # ------------------------------------------------------------------ tick
    def reference(self) -> FloatArray:
        return core.vrb_position(self.eta, self.formation.base_m[self.index])

    def tick(
        self,
        now_s: float,
        own_covariance_m2: FloatArray,
        eta_rate_cmd: FloatArray,
        active: bool,
    ) -> TickOutput:
        """One control period: assemble `StepInput` from the neighbour table and run `core.step`."""
        if self._started_at_s is None:
            self._started_at_s = now_s
        dt_s = self.params.dt_s
        v_max = self.params.v_max_m_s
        since = self._nb_sent_s if self.age_from_sent else self._nb_received_s
        covariances = self._nb_cov.copy()
        covariances[self.index] = own_covariance_m2
        reported = covariances.copy()  # as broadcast, before any staleness inflation
        lead_s = [0.0] * self.n
        ages_s = [0.0] * self.n
        reach_m = [0.0] * self.n
        mask = [False] * self.n
        constrained = [True] * self.n
        silent: list[int] = []
        outside: list[int] = []  # out of the pair constraints: obstacles, in index order
        views: dict[str, NeighbourView] = {}
        for j in self._others:
            if not self._heard[j]:
                # Never heard from: it is not flying the formation with us (not started, or cut
                # off since before we started). It stays out of consensus and of the pair
                # constraints and is avoided as an uncertain obstacle where the configuration
                # puts it at the start (its configured Σ). Inflating its Σ by v_max·(time since
                # we started) instead would grow the pair constraints without bound and blow
                # the formation up while a neighbour process is merely slow to start.
                silent.append(j)
                outside.append(j)
                constrained[j] = False
                views[self.ids[j]] = NeighbourView(now_s - self._started_at_s, True, True, False)
                continue
            data_age_s = max(0.0, now_s - since[j])
            alive = self._nb_alive[j]
            stale, lost = freshness(
                self.runtime,
                max(0.0, now_s - self._nb_received_s[j]),
                data_age_s,
                alive,
                self._nb_healthy[j],
            )
            # Delay compensation: a copy sent at t_j was computed for t_j + Δt (eq. 42); bring
            # it to now with its feed-forward rate (command + repulsion, no consensus term),
            # so consensus neither drags on late data nor oscillates through the delay.
            lead_cap_s = self.max_lead_s if self.by_prediction else self.stale_after_s
            lead_s[j] = min(max(data_age_s - dt_s, -dt_s), lead_cap_s)
            ages_s[j] = min(data_age_s, lead_cap_s + dt_s)
            reach_m[j] = v_max * min(data_age_s, LOST_INFLATION_CAP_S)
            if lost and self.by_prediction:
                grow_m = 0.0  # an obstacle: its reach is added to its radius below
            elif lost or (stale and not self.by_prediction):
                # Where it last said it was, it may have flown on at v_max since.
                grow_m = reach_m[j]
            elif self.by_prediction:
                rho_m_s = math.sqrt(self._nb_error_var[j])
                grow_m = min(v_max * data_age_s, rho_m_s * max(lead_s[j], 0.0))
                if stale:
                    # Predictable until its data stopped; reachable at v_max from then on.
                    silent_s = now_s - self._nb_received_s[j] - self.stale_after_s
                    grow_m += v_max * min(max(silent_s, 0.0), LOST_INFLATION_CAP_S)
            else:
                grow_m = 0.0
            if grow_m > 0.0:
                covariances[j, 0, 0] += grow_m * grow_m
                covariances[j, 1, 1] += grow_m * grow_m
            if lost:
                constrained[j] = False
                outside.append(j)
            elif not stale:
                mask[j] = True
            late = not stale and data_age_s > 2.0 * self.state_period_s
            views[self.ids[j]] = NeighbourView(data_age_s, stale, lost, alive, late)
        etas = self._nb_eta + np.array(lead_s)[:, None] * self._nb_eta_rate
        if self.by_prediction:
            # Each copy was computed at now − data age, under the command of that tick.
            etas += self._commands.change(now_s - np.array(ages_s), now_s)
        self._commands.append(now_s, np.asarray(eta_rate_cmd, dtype=np.float64))
        etas[self.index] = self.eta
        for j in silent:
            etas[j] = self.eta
        extra_obstacles: list[tuple[float, float, float]] = []
        for j in outside:
            # A lost neighbour no longer follows the formation: an uncertain circular obstacle
            # at its last known position (a silent one at its start), enlarged by ξ√λ_max of
            # its Σ and by how far it may have flown since (a hard bound, so added, not
            # multiplied by ξ as a v_max·age inflation of Σ would: "reachable" does that).
            centre_m = self._nb_position[j] if self._heard[j] else self._start_positions[j]
            spread_m = self.params.xi * math.sqrt(_lambda_max(covariances[j]))
            if self.by_prediction and self._heard[j]:
                spread_m += reach_m[j]
            extra_obstacles.append(
                (
                    float(centre_m[0]),
                    float(centre_m[1]),
                    float(self.formation.radii_m[j]) + spread_m,
                )
            )

        if not active:
            self.safety.on_inactive()
            return TickOutput(self.eta.copy(), self.reference(), None, views, moved=False)

        obstacles = self._static_obstacles
        if extra_obstacles:
            obstacles = np.vstack([obstacles, np.asarray(extra_obstacles, dtype=np.float64)])
        heard = [j for j in self._others if self._heard[j]]
        nb = guard_neighbours(
            self._nb_report,
            heard,
            [views[self.ids[j]].age_s for j in heard],
            [not views[self.ids[j]].lost for j in heard],
        )
        formation, eta, result, reference, report = self.safety.step(
            self.formation,
            core.StepInput(
                index=self.index,
                eta=self.eta,
                neighbour_etas=etas,
                consensus_mask=np.array(mask),
                covariances_m2=covariances,
                eta_rate_cmd=np.asarray(eta_rate_cmd, dtype=np.float64),
                obstacles=obstacles,
                constraint_mask=np.array(constrained),
                repulsion_covariances_m2=reported,
            ),
            reported,
            nb,
            tuple(self.ids[j] for j in heard),
        )
        self.formation = formation
        self.eta = eta
        return TickOutput(eta, reference, result, views, moved=True, safety=report)
