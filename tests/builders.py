"""Builders of the messages and swarm configs the tests (and bench/) construct by the dozen.

Each builder fills a message's required fields with one plain, valid default and takes every
field as a keyword, so a test names only what it is about: `agent_state("uav2", seq=9,
eta=(...))` instead of ten lines of which nine are the same in every file.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from swarmform.transport.messages import AgentState, Telemetry

STATE_DEFAULTS: dict[str, Any] = {
    "sent_time_s": 0.0,
    "eta": (0.0, 1.0, 1.0, 0.0, 0.0),
    "position_m": (0.0, 0.0),
    "covariance_m2": (0.01, 0.0, 0.01),
    "radius_m": 0.4,
    "mode": "active",
    "healthy": True,
    "airborne": True,
}
"""A healthy, airborne, active agent at the origin with η = (0, 1, 1, 0, 0)."""

TELEMETRY_DEFAULTS: dict[str, Any] = {
    "sent_time_s": 0.0,
    "mode": "idle",
    "armed": False,
    "airborne": False,
    "tick": 0,
    "missed_ticks": 0,
    "tick_jitter_p99_s": 0.0,
}
"""An idle agent on the ground that has not ticked yet."""


def agent_state(sender_id: str = "a", seq: int = 1, **fields: Any) -> AgentState:
    """An AgentState of `sender_id`: STATE_DEFAULTS with `fields` in their place."""
    return AgentState(sender_id=sender_id, seq=seq, **{**STATE_DEFAULTS, **fields})


def telemetry(sender_id: str = "a", seq: int = 1, **fields: Any) -> Telemetry:
    """A Telemetry of `sender_id`: TELEMETRY_DEFAULTS with `fields` in their place."""
    return Telemetry(sender_id=sender_id, seq=seq, **{**TELEMETRY_DEFAULTS, **fields})


def swarm_toml(
    name: str,
    ids: Iterable[str],
    *,
    shape: str | None = "grid",
    initial_eta: tuple[float, ...] | None = (0.0, 10.0, 10.0, 0.0, 0.0),
    extra: str = "",
) -> str:
    """A swarm config's text: `[swarm]` with `name`, `shape`, `initial_eta` (None leaves a
    key out, for its default) and one `[[swarm.agents]]` per id, then `extra` verbatim."""
    lines = ["", "[swarm]", f'name = "{name}"']
    if shape is not None:
        lines.append(f'shape = "{shape}"')
    if initial_eta is not None:
        lines.append(f"initial_eta = [{', '.join(str(float(v)) for v in initial_eta)}]")
    for agent_id in ids:
        lines += ["[[swarm.agents]]", f'id = "{agent_id}"']
    return "\n".join(lines) + "\n" + extra.lstrip("\n")


def script_toml(*steps: tuple[float, str], table: str = "step") -> str:
    """An operator script: one `[[table]]` per (at_s, body), `body` its other TOML lines
    (`'command = "activate"'`, `"rate = {t_y = 1.0}"`). `table="scenario.step"` for a
    config's `[scenario]` script."""
    return "".join(f"\n[[{table}]]\nat_s = {at_s}\n{body}" for at_s, body in steps) + "\n"
