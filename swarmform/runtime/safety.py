"""The output side of one drone's planner: shape morphs, hold-when-infeasible, the guard.

`FormationAgent.tick` assembles the step's inputs from the neighbour table; `PlannerSafety`
runs the step and decides what reaches the vehicle (pure: no I/O, no clock):

1. **Morph** (:mod:`swarmform.core.morph`). A shape change in progress blends the base;
   the step gets the blended base of the new reference, the previous one (for the true
   speed limit) and the current pairs plus the path pairs, so the scale grows first and the
   blend waits for it.
2. **Hold, not thrash** (issue 9 item 7). When the projection is infeasible, or the new
   parameters would move some robot deeper into an obstacle's clearance (eq. 45, ``rho < 0``
   and decreasing), or leave one inside it while some planned pair misses its bound — the
   pair constraints cannot be met where the formation is — the step is not taken: the
   reference stays where it is, eta moves by consensus alone (eq. 10's
   term, so the copies stay together), and the reason and the pairs are reported. Every
   tick tries the full step again and resumes as soon as it is admissible. Clean runs never
   hold: their smallest clearance is metres (``rho >= 1.9`` m in the shipped scenarios).
3. **Guard** (:mod:`swarmform.core.guard`) on the reference about to be sent, against the
   neighbours' own reports, then the speed limit on what is actually sent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from swarmform import core
from swarmform.core import guard as core_guard
from swarmform.core import morph as core_morph
from swarmform.core.apf import clearances_m
from swarmform.core.chance import lambda_max, required_distance_m
from swarmform.core.consensus import consensus_term
from swarmform.core.constraints import required_distances_m
from swarmform.core.formation import PairSet, is_centred

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

MORPH_BUFFER_M = 0.25
"""Extra distance the path pairs ask for: the blend runs at full speed once the whole
remaining path holds with this much to spare (and slows down continuously below it)."""
MORPH_SPEED_SHARE = 0.5
"""Share of v_max the base motion of a morph may use; the rest is left to eta."""
RHO_WORSE_M = 1e-9
"""An obstacle clearance below zero counts as entered further only beyond this change."""


@dataclass
class Morph:
    """A shape change in progress: drone-order bases at tau = 0 and 1, progress tau."""

    start_m: FloatArray
    end_m: FloatArray
    seq: int
    tau: float = 0.0
    centred: bool = True
    """Both ends centred (a shape morph); False for a planned join's start (`core.morph`)."""


@dataclass
class SafetyReport:
    """What the output side did at one tick (telemetry, console, trace)."""

    holding: bool = False
    reason: str | None = None
    pairs: tuple[str, ...] = ()
    guard_acted: bool = False
    guard_held: bool = False
    guard_neighbours: tuple[str, ...] = ()
    morph_tau: float | None = None


@dataclass
class SafetyCounters:
    """Cumulative counts since start (telemetry)."""

    guard_acted: int = 0
    guard_held: int = 0
    hold_ticks: int = 0
    shape_refused: int = 0
    refusals: list[str] = field(default_factory=list)


class PlannerSafety:
    """Morph, hold and guard around `core.step` for one agent (module docstring)."""

    def __init__(
        self,
        ids: tuple[str, ...],
        index: int,
        params: core.ControllerParams,
        radii_m: FloatArray,
    ) -> None:
        self.ids = ids
        self.index = index
        self.params = params
        self.radii_m = radii_m
        self.guard_params = core_guard.GuardParams(
            params.dt_s, params.v_max_m_s, params.clearance_m, params.xi,
            params.obstacle_clearance_m,
        )
        self.morph: Morph | None = None
        self.counters = SafetyCounters()
        self.in_force_m: FloatArray | None = None
        self.last = SafetyReport()
        self.guard_enabled = True
        """False only to show what the guard prevents (tests, comparisons)."""

    # ------------------------------------------------------------------ shapes
    def start_morph(
        self,
        current_base_m: FloatArray,
        goal_m: FloatArray,
        assignment: Sequence[int] | None,
        seq: int,
    ) -> str | None:
        """Begin a morph to the new shape ``goal_m`` (slot order) under ``assignment``; the
        refusal reason, or None when accepted. ``current_base_m`` is the base in force now
        (mid-morph: the blend reached so far)."""
        n = len(self.ids)
        reason: str | None = None
        if assignment is None:
            reason = "no slot assignment sent with the shape command"
        elif not core_morph.is_permutation(assignment, n):
            reason = f"slot assignment is not a permutation of 0..{n - 1}"
        else:
            end = core_morph.assigned(goal_m, assignment)
            reason = core_morph.refusal(current_base_m, end, self.ids)
            if reason is None:
                start = np.array(current_base_m, copy=True)
                self.morph = Morph(start, end, seq, centred=is_centred(start))
                return None
        self.counters.shape_refused += 1
        self.counters.refusals = [*self.counters.refusals, reason][-4:]
        return reason

    def current_base_m(self, formation: core.Formation) -> FloatArray:
        if self.morph is None:
            return np.array(formation.base_m, copy=True)
        return core_morph.blend(self.morph.start_m, self.morph.end_m, self.morph.tau)

    # ------------------------------------------------------------------ tick
    def on_inactive(self) -> None:
        self.in_force_m = None

    def _morph_inputs(
        self, formation: core.Formation, inp: core.StepInput
    ) -> tuple[core.Formation, core.StepInput, float]:
        """The blended formation, the step input with its pairs and previous base, and the
        new tau (module docstring, step 1)."""
        m = self.morph
        assert m is not None
        p = self.params
        sx, sy = float(inp.eta[1]), float(inp.eta[2])
        excluded: frozenset[int] = frozenset()
        if inp.constraint_mask is not None and not bool(np.all(inp.constraint_mask)):
            excluded = frozenset(
                int(j) for j in np.flatnonzero(~inp.constraint_mask) if j != self.index
            )
        base_pairs = formation.pairs(self.index, p.constraint_set, excluded)
        path = core_morph.path_pairs(
            base_pairs, m.start_m, m.end_m, (sx, sy), m.tau, MORPH_BUFFER_M
        )
        required = required_distances_m(
            path, inp.covariances_m2, p.clearance_m, p.xi, None
        )
        margin = core_morph.path_margin_m(path, required, (sx, sy))
        rate = core_morph.blend_rate(
            m.start_m, m.end_m, (sx, sy), MORPH_SPEED_SHARE * p.v_max_m_s,
            margin + MORPH_BUFFER_M, MORPH_BUFFER_M,
        )
        tau_new = min(1.0, m.tau + rate * p.dt_s)
        previous = core_morph.blend(m.start_m, m.end_m, m.tau)
        blended = core.Formation(
            core_morph.blend(m.start_m, m.end_m, tau_new),
            formation.radii_m,
            require_centred=m.centred,
        )
        now_pairs = blended.pairs(self.index, p.constraint_set, excluded)
        rows = [now_pairs]
        if tau_new < 1.0:
            rows.append(
                core_morph.path_pairs(
                    now_pairs, m.start_m, m.end_m, (sx, sy), tau_new, MORPH_BUFFER_M
                )
            )
        pairs = _concat(rows)
        return blended, dataclasses.replace(inp, pairs=pairs, previous_base_m=previous), tau_new

    def step(
        self,
        formation: core.Formation,
        inp: core.StepInput,
        repulsion_covariances_m2: FloatArray,
        neighbours: core_guard.Neighbours,
        neighbour_ids: tuple[str, ...],
    ) -> tuple[core.Formation, FloatArray, core.StepResult, FloatArray, SafetyReport]:
        """One tick: ``(formation in force, new eta, the step's result, reference to send,
        report)``."""
        p = self.params
        report = SafetyReport()
        step_formation, step_inp, tau_new = formation, inp, 1.0
        if self.morph is not None:
            step_formation, step_inp, tau_new = self._morph_inputs(formation, inp)
        # P, the reference in force: before the first of this activation, the own slot at the
        # tick's start (where a drone that needed no join is), so that a guard correction on
        # the first tick is clipped to v_max dt from there as every later one is
        anchor_m = (
            core.vrb_position(inp.eta, formation.base_m[self.index])
            if self.in_force_m is None
            else self.in_force_m
        )
        result = core.step(step_formation, p, step_inp)
        reason, pairs = self._inadmissible(
            formation, step_formation, inp, result, repulsion_covariances_m2
        )
        if reason is not None:
            report.holding, report.reason, report.pairs = True, reason, pairs
            self.counters.hold_ticks += 1
            cons, _ = consensus_term(
                inp.eta, inp.neighbour_etas, inp.consensus_mask, self.index,
                p.consensus_gain, p.normalise_consensus,
            )
            eta = inp.eta - p.dt_s * cons
            proposed = anchor_m
            formation_out = formation
        else:
            eta = result.eta
            proposed = result.reference_m
            formation_out = step_formation
            if self.morph is not None:
                self.morph.tau = tau_new
                if tau_new >= 1.0:
                    formation_out = core.Formation(self.morph.end_m, formation.radii_m)
                    self.morph = None
        if self.morph is not None:
            report.morph_tau = self.morph.tau
        if not self.guard_enabled:
            self.in_force_m = np.array(proposed, dtype=np.float64, copy=True)
            self.last = report
            return formation_out, eta, result, proposed, report
        guarded = core_guard.guard_reference(
            proposed,
            anchor_m,
            float(self.radii_m[self.index]),
            inp.covariances_m2[self.index],
            neighbours,
            self.guard_params,
            inp.obstacles,
        )
        if guarded.acted:
            report.guard_acted = True
            report.guard_held = guarded.held
            report.guard_neighbours = tuple(
                neighbour_ids[k] for k in np.flatnonzero(guarded.violated).tolist()
            )
            self.counters.guard_acted += 1
            self.counters.guard_held += int(guarded.held)
        reference = guarded.reference_m
        self.in_force_m = np.array(reference, dtype=np.float64, copy=True)
        self.last = report
        return formation_out, eta, result, reference, report

    def _inadmissible(
        self,
        formation: core.Formation,
        step_formation: core.Formation,
        inp: core.StepInput,
        result: core.StepResult,
        repulsion_covariances_m2: FloatArray,
    ) -> tuple[str | None, tuple[str, ...]]:
        """(reason, pairs) when the step must not be taken (module docstring, step 2)."""
        d = result.diagnostics
        if d.infeasible:
            short = np.flatnonzero(d.margin_m < 0.0)
            return "pair constraints infeasible", tuple(
                f"{self.ids[int(d.pair_index[k, 0])]}-{self.ids[int(d.pair_index[k, 1])]}"
                for k in short[:8].tolist()
            )
        if inp.obstacles.shape[0] == 0:
            return None, ()
        p = self.params
        cov = repulsion_covariances_m2
        if p.repulsion_set == "all":
            who = np.arange(formation.n)
            if inp.constraint_mask is not None:
                who = np.flatnonzero(inp.constraint_mask | (np.arange(formation.n) == self.index))
        else:
            who = np.array([self.index])
        inflation = required_distance_m(
            formation.radii_m[who],
            p.obstacle_clearance_m,
            p.xi,
            lambda_max(cov[who, 0, 0], 0.5 * (cov[who, 0, 1] + cov[who, 1, 0]), cov[who, 1, 1]),
        )
        before = core.vrb_positions(inp.eta, formation.base_m[who])
        after = core.vrb_positions(result.eta, step_formation.base_m[who])
        rho_before = clearances_m(before[:, 0], before[:, 1], inp.obstacles, inflation)[0]
        moved_m = np.hypot(after[:, 0] - before[:, 0], after[:, 1] - before[:, 1])
        if float((rho_before - moved_m).min()) > RHO_WORSE_M:
            return None, ()  # eq. 45's clearance is 1-Lipschitz in the point: none enters
        rho_after = clearances_m(after[:, 0], after[:, 1], inp.obstacles, inflation)[0]
        inside = rho_after < 0.0
        worse = inside & (rho_after < rho_before - RHO_WORSE_M)
        if not bool(worse.any()):
            # inside but leaving: admissible only while the pairs hold at the new parameters
            # (otherwise the pair constraints cannot be met where the formation is)
            if not bool(inside.any()):
                return None, ()
            margins = d.margin_m
            if not margins.size or float(margins.min()) >= -1e-6:
                return None, ()
            worse = inside
        return "obstacle clearance would be entered", tuple(
            f"{self.ids[int(who[k])]}-obstacle" for k in np.flatnonzero(worse)[:8].tolist()
        )


def _concat(sets: list[PairSet]) -> PairSet:
    """One pair set holding the rows of several (the morph's current and path pairs)."""
    if len(sets) == 1:
        return sets[0]
    return PairSet.from_differences(
        np.concatenate([s.dc_x_m for s in sets]),
        np.concatenate([s.dc_y_m for s in sets]),
        np.concatenate([s.radius_sum_m for s in sets]),
        np.concatenate([s.first for s in sets]),
        np.concatenate([s.second for s in sets]),
    )


def guard_neighbours(
    report_table: FloatArray, rows: list[int], age_s: list[float], following: list[bool]
) -> core_guard.Neighbours:
    """The guard's view of the neighbours ``rows`` (those heard from): their rows of the
    node's (N, ``core.guard.COLUMNS``) table with this tick's ages, and whether each follows
    the formation (not lost)."""
    table = report_table[np.array(rows, dtype=np.intp)]
    table[:, core_guard.AGE] = age_s
    table[:, core_guard.ALONE] = [0.0 if f else 1.0 for f in following]
    return core_guard.Neighbours(table)


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None
