"""The operator's inputs and the flight's start, read back from a recording.

The flight's start t₀ is the instant every agent had spoken (the first frame a `report` of
the recording can have); the initial state is the agents' mean η then. The recorded
`RateCommand` and `ModeCommand` streams become a script (`console.script.Recorder`: a rate
step only when the rate or deadman changes, every command once — its retries repeat its seq;
a mode command's `effective_time_s` is honoured), timed as log time − t₀; an input before
t₀ plays at 0, in order. Commands a scenario script cannot carry are skipped and counted.
Used by `report` (the figures' event markers) and by the "what if" replays
(`experiment.whatif`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np

from swarmform.config.models import ScenarioCommand, SwarmformConfig
from swarmform.config.models import ScriptStep as ConfigStep
from swarmform.console.mapping import PARAMETERS
from swarmform.console.script import Recorder as ScriptRecorder
from swarmform.console.script import ScriptStep
from swarmform.recording.mcap_io import iter_recording, monotonic_offset_s
from swarmform.transport.codec import Rejection
from swarmform.transport.keys import KeyKind
from swarmform.transport.messages import AgentState, ModeCommand, RateCommand

SCENARIO_COMMANDS: tuple[str, ...] = get_args(ScenarioCommand)
"""What a `[[scenario.step]]` may command (config.models.ScriptStep)."""


@dataclass(frozen=True)
class RecordedFlight:
    """What a recording says about its flight: start, initial η, operator script, length."""

    start_s: float
    """t₀ on the host's monotonic clock (module doc)."""
    initial_eta: tuple[float, float, float, float, float]
    steps: list[ScriptStep]
    duration_s: float
    skipped_commands: int


def flight_from_recording(path: Path, config: SwarmformConfig) -> RecordedFlight:
    """Read the flight's start, initial state and operator inputs (module doc)."""
    offset_s = monotonic_offset_s(path)
    ids = set(config.swarm.agent_ids)
    latest: dict[str, AgentState] = {}
    start_s: float | None = None
    initial: tuple[float, float, float, float, float] | None = None
    last_state_s = 0.0
    inputs: list[tuple[float, RateCommand | ModeCommand]] = []
    for record in iter_recording(path):
        if record.kind not in (KeyKind.STATE, KeyKind.RATE, KeyKind.MODE):
            continue
        msg = record.message()
        if isinstance(msg, Rejection):
            continue
        t_s = record.log_time_ns * 1e-9 + offset_s
        if isinstance(msg, AgentState):
            if msg.sender_id not in ids:
                continue
            latest[msg.sender_id] = msg
            last_state_s = t_s
            if start_s is None and len(latest) == len(ids):
                start_s = t_s
                mean = np.mean([s.eta for s in latest.values()], axis=0)
                initial = (
                    float(mean[0]),
                    float(mean[1]),
                    float(mean[2]),
                    float(mean[3]),
                    float(mean[4]),
                )
        elif isinstance(msg, RateCommand | ModeCommand):
            inputs.append((t_s, msg))
    if start_s is None or initial is None:
        raise ValueError(f"{path}: not every agent of {config.swarm.name} has a recorded state")
    script = ScriptRecorder(start_s)
    skipped = 0
    seen: set[int] = set()
    for t_s, msg in inputs:
        if isinstance(msg, RateCommand):
            script.rate(t_s, np.array(msg.eta_rate, dtype=np.float64), msg.deadman)
        elif msg.seq in seen:
            continue  # a retry of a command not yet acknowledged: the same seq, one command
        elif msg.command in SCENARIO_COMMANDS:
            seen.add(msg.seq)
            at_s = t_s
            if msg.effective_time_s is not None:
                at_s += max(0.0, msg.effective_time_s - msg.sent_time_s)
            script.command(at_s, msg.command, msg.shape)
        else:
            skipped += 1
    steps = sorted(
        (_clamped(s) for s in script.steps), key=lambda s: s.at_s
    )  # stable: order kept within an instant
    return RecordedFlight(start_s, initial, steps, last_state_s - start_s, skipped)


def _clamped(step: ScriptStep) -> ScriptStep:
    if step.at_s >= 0.0:
        return step
    return ScriptStep(0.0, step.command, step.shape, step.rate, step.deadman)


def step_mapping(step: ScriptStep) -> dict[str, Any]:
    """A script step as a `[[scenario.step]]` table."""
    table: dict[str, Any] = {"at_s": step.at_s}
    if step.command is not None:
        table["command"] = step.command
    if step.shape is not None:
        table["shape"] = step.shape
    if step.rate is not None:
        table["rate"] = {p: float(v) for p, v in zip(PARAMETERS, step.rate, strict=True)}
        table["deadman"] = step.deadman
    return table


def config_steps(flight: RecordedFlight) -> list[ConfigStep]:
    """The flight's script as validated `[[scenario.step]]` entries."""
    return [ConfigStep.model_validate(step_mapping(s)) for s in flight.steps]
