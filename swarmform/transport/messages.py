"""Typed, immutable messages exchanged over the bus (CONTRACTS.md "Messages").

Why frozen dataclasses of tuples (not numpy arrays): a message is a value that crosses threads
(Zenoh callback thread -> agent loop) and processes; immutability makes sharing it without
copies safe, tuples encode to msgpack arrays directly, and equality is exact, which the codec
round-trip tests rely on. The ``*_array`` properties give numpy views for the math.

Every message carries the common header ``schema`` (wire version, ``SCHEMA_VERSION``),
``sender_id`` (must equal the id in the key expression, checked by the codec), ``seq``
(per-sender, per-kind counter >= 0, lets receivers drop reordered/duplicated samples) and
``sent_time_s`` (sender's monotonic clock; only differences of one sender's times mean anything).

Each field's annotation names its wire type (``transport.wire``): ``transport.schema`` derives
the encoder, the strict decoder and the recorded JSON Schema of every message from these
dataclasses, so a field is declared once, here.

Construction does not validate (the sender builds them from already-checked values);
``codec.decode`` validates everything that arrives from the network.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Literal, get_args

import numpy as np
import numpy.typing as npt

from swarmform.transport.wire import (
    COUNT,
    Bool,
    Count,
    Counters,
    Covariance,
    Doc,
    Float,
    LinkCounters,
    Name,
    NonNegative,
    OptCount,
    OptFloat,
    OptName,
    OptPermutation,
    OptText,
    OptVec2,
    Positive,
    RejectReason,
    Vec2,
    Vec5,
    Warnings,
    WireType,
    fail,
    map_of,
    one_of,
    record,
)

SCHEMA_VERSION = 1
"""Wire schema version; a receiver rejects any other value (no silent reinterpretation)."""

ModeCommandName = Literal["activate", "takeoff", "land", "hold", "resume", "shape", "estop"]
MODE_COMMANDS: tuple[str, ...] = get_args(ModeCommandName)
"""Every command a ModeCommand may carry; anything else is rejected by the codec."""

MAX_ACKED_SEQS = 32
"""Most mode-command seqs one Telemetry acknowledges (the newest ones accepted)."""


def _seqs(name: str, v: object) -> tuple[int, ...]:
    if not isinstance(v, list | tuple):
        fail(RejectReason.WRONG_TYPE, f"{name}: expected array, got {type(v).__name__}")
    if len(v) > MAX_ACKED_SEQS:
        fail(RejectReason.INVALID_VALUE, f"{name}: more than {MAX_ACKED_SEQS} entries")
    return tuple(COUNT.check(f"{name}[{i}]", x) for i, x in enumerate(v))


Seqs = Annotated[
    tuple[int, ...],
    WireType(
        _seqs, list, {"type": "array", "items": {"type": "integer"}, "maxItems": MAX_ACKED_SEQS}
    ),
]

STATE_LATENCY_KEY = "_state_latency"
"""Telemetry `links` entry in which an agent reports its measured state latency (p50/p99)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class _Header:
    """The fields every message starts with (see the module doc)."""

    sender_id: Name
    seq: Count
    sent_time_s: Annotated[Float, Doc("sender's monotonic clock (s)")]
    schema: Count = SCHEMA_VERSION


@dataclass(frozen=True, slots=True, kw_only=True)
class AgentState(_Header):
    """One agent's broadcast state: its copy of η plus its position estimate.

    ``eta`` = (phi_rad, s_x, s_y, t_x_m, t_y_m); ``position_m`` the estimate mean (ENU, swarm
    frame); ``covariance_m2`` = (xx, xy, yy) of the 2x2 position covariance Σ (symmetric, so
    three numbers), used by the neighbours' chance constraints. ``reference_m`` is the
    position reference just sent to the vehicle (eq. 41); ``eta_rate`` its feed-forward rate
    (operator command + repulsion, without the consensus term; receivers extrapolate η by it
    over the message's age); ``true_position_m`` is the ground
    truth, known only to simulated vehicles (None otherwise), so monitors can count real
    collisions; ``tick_time_s`` the sender's tick instant its η was computed at (None: the send
    time); ``projection_acted`` / ``infeasible`` are the step's diagnostics.
    ``position_valid`` is False while the agent has no estimate from its vehicle (an autopilot
    that has not reported a position yet): ``position_m`` is then a placeholder, not a
    position, and monitors and metrics ignore it.
    """

    eta: Annotated[Vec5, Doc("(phi_rad, s_x, s_y, t_x_m, t_y_m)")]
    position_m: Annotated[Vec2, Doc("position estimate mean, ENU (m)")]
    covariance_m2: Annotated[Covariance, Doc("(xx, xy, yy) of the position covariance (m^2)")]
    radius_m: Positive
    mode: Name
    healthy: Bool
    airborne: Bool
    reference_m: Annotated[Vec2, Doc("position reference sent to the vehicle (m)")] = (0.0, 0.0)
    eta_rate: Annotated[Vec5, Doc("rate of eta, per second")] = (0.0, 0.0, 0.0, 0.0, 0.0)
    true_position_m: Annotated[OptVec2, Doc("simulated ground truth (m)")] = None
    tick_time_s: OptFloat = None
    projection_acted: Bool = False
    infeasible: Bool = False
    position_valid: Annotated[Bool, Doc("False: position_m is no vehicle estimate yet")] = True

    @property
    def eta_array(self) -> npt.NDArray[np.float64]:
        """η as a fresh (5,) float64 array."""
        return np.array(self.eta, dtype=np.float64)

    @property
    def position_array_m(self) -> npt.NDArray[np.float64]:
        """Position estimate as a fresh (2,) float64 array."""
        return np.array(self.position_m, dtype=np.float64)

    @property
    def covariance_matrix_m2(self) -> npt.NDArray[np.float64]:
        """Σ as a fresh symmetric (2,2) float64 array."""
        xx, xy, yy = self.covariance_m2
        return np.array([[xx, xy], [xy, yy]], dtype=np.float64)


@dataclass(frozen=True, slots=True, kw_only=True)
class RateCommand(_Header):
    """Operator's commanded rate of η (applied directly, ALGORITHM step 2).

    ``deadman`` is the operator's dead-man switch: False means "I am not holding it", and the
    agents must treat the rate as zero.
    """

    eta_rate: Annotated[Vec5, Doc("rate of eta, per second")]
    deadman: Bool

    @property
    def eta_rate_array(self) -> npt.NDArray[np.float64]:
        """η rate as a fresh (5,) float64 array."""
        return np.array(self.eta_rate, dtype=np.float64)


@dataclass(frozen=True, slots=True, kw_only=True)
class ModeCommand(_Header):
    """Operator's discrete command; sent reliably.

    ``shape`` names the target shape for ``command == "shape"`` (and only then is it required);
    ``effective_time_s`` is an operator-clock time at which every agent applies the command
    (so the swarm switches together), None for "as soon as received". ``assignment`` (shape
    commands) is the console's minimum-sum-of-squared-distances slot assignment, a
    permutation of 0..N-1 (checked by the codec): every agent morphs with the same one
    (`core.morph`); agents refuse a shape command without one.
    """

    command: Annotated[ModeCommandName, one_of(MODE_COMMANDS, RejectReason.UNKNOWN_MODE_COMMAND)]
    shape: OptName = None
    effective_time_s: OptFloat = None
    assignment: Annotated[
        OptPermutation, Doc("shape: drone i (swarm order) takes slot assignment[i] of the shape")
    ] = None


@dataclass(frozen=True, slots=True, kw_only=True)
class NeighbourStatus:
    """How one agent sees one neighbour (part of Telemetry)."""

    alive: Bool
    age_s: NonNegative
    stale: Bool
    late: Annotated[Bool, Doc("flowing but older than two control periods")] = False


Neighbours = Annotated[
    Mapping[str, NeighbourStatus],
    map_of(record(NeighbourStatus)),
    Doc("neighbour id -> how this agent sees it"),
]


@dataclass(frozen=True, slots=True, kw_only=True)
class Telemetry(_Header):
    """Agent health and controller diagnostics for monitors (~2 Hz).

    Mapping fields are plain dicts for easy msgpack mapping; treat them as read-only.
    ``min_margin_m`` is None when no pair is constrained (so no +inf on the wire);
    ``last_mode_seq_acked`` is None before the first ModeCommand; ``mode_seqs_acked`` are the
    exact seqs of the newest mode commands the agent accepted (a console counts a command as
    acknowledged only when its own seq is there, never because a higher one was seen).
    ``links`` maps src_id -> NETEM counters (sent, delivered, dropped, ... as numbers).
    ``rejected`` counts payloads the transport refused by reason, and operator messages the
    agent refused (``operator_future_seq``, ``operator_out_of_order``,
    ``operator_far_effective_time``), and the own vehicle's covariances replaced by the cap
    (``own_sigma_invalid``, ``own_sigma_cap``; `FormationAgent.own_covariance`);
    ``neighbour_rejected`` counts neighbour states the planner refused, by reason
    (``runtime.formation_agent.REJECT_REASONS``); ``faults`` the ticks that raised (each held
    the vehicle).
    """

    mode: Name
    armed: Bool
    airborne: Bool
    tick: Count
    missed_ticks: Count
    tick_jitter_p99_s: NonNegative
    neighbours: Neighbours = field(default_factory=dict)
    links: Annotated[LinkCounters, Doc("src id -> netem link counters")] = field(
        default_factory=dict
    )
    min_margin_m: OptFloat = None
    constraint_active: Bool = False
    infeasible: Bool = False
    projection_acted: Bool = False
    speed_limited: Bool = False
    last_mode_seq_acked: OptCount = None
    operator_failsafe: Bool = False
    warnings: Warnings = ()
    rejected: Counters = field(default_factory=dict)
    holding: Annotated[Bool, Doc("the step was inadmissible: the reference holds")] = False
    infeasible_reason: Annotated[OptText, Doc("why the agent holds (None: it does not)")] = None
    infeasible_pairs: Annotated[Warnings, Doc("pairs 'a-b' (or 'a-obstacle') it holds for")] = ()
    guard_acted: Annotated[Count, Doc("ticks the separation guard changed the reference")] = 0
    guard_held: Annotated[Count, Doc("ticks the guard found no safe point and held")] = 0
    guard_neighbours: Annotated[Warnings, Doc("neighbours the guard last acted for")] = ()
    hold_ticks: Annotated[Count, Doc("ticks held because the step was inadmissible")] = 0
    shape_refused: Annotated[Count, Doc("shape commands refused")] = 0
    morph_progress: Annotated[OptFloat, Doc("blend of a shape morph in progress, 0..1")] = None
    altitude_m: Annotated[OptFloat, Doc("vehicle altitude above home (m); None: unknown")] = None
    mode_seqs_acked: Annotated[Seqs, Doc("the exact operator command seqs accepted")] = ()
    neighbour_rejected: Annotated[Counters, Doc("neighbour states refused, by reason")] = field(
        default_factory=dict
    )
    faults: Annotated[Count, Doc("ticks that raised (each held the vehicle)")] = 0
    takeover: Annotated[
        OptText, Doc("why the autopilot flies the drone on its own (None: it follows the agent)")
    ] = None
    takeovers: Annotated[Count, Doc("autopilot takeovers seen since start")] = 0
    late_commands: Annotated[
        Count, Doc("timed operator commands received after their instant, applied on receipt")
    ] = 0


Message = AgentState | RateCommand | ModeCommand | Telemetry
"""Any message the bus carries."""
