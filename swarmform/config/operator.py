"""Operator-link settings shared by the console (sender) and the agents (receiver).

Both ends read the same model so that the console's publishing rate and the
agents' staleness thresholds cannot drift apart: an agent zeroes the commanded
rate when the newest RateCommand is older than `hold_after_s`, which only makes
sense if the console publishes well inside that window (checked below).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

DEFAULT_SHAPES: tuple[str, ...] = ("grid", "line", "circle", "triangle")


MAX_SHAPE_LEAD_S = 30.0
"""Upper bound of `shape_lead_s`: an agent refuses a command to take effect later than this
after it was sent (`runtime.commands`), since no console can have issued it."""


class OperatorConfig(BaseModel):
    """How the operator commands the swarm and how agents react when it goes quiet."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rate_hz: float = Field(default=20.0, ge=1.0, le=200.0)
    """RateCommand publishing frequency (best effort, so it must be a steady stream)."""
    hold_after_s: float = Field(default=0.5, gt=0.0)
    """An agent applies zero rate when the newest RateCommand is older than this."""
    operator_lost_after_s: float = Field(default=5.0, gt=0.0)
    """No operator message at all for this long triggers `failsafe`."""
    failsafe: Literal["hold", "land"] = "hold"
    profile: str = "operator/joystick/default.toml"
    """Mapping profile (path relative to the working directory or absolute)."""
    deadman_required: bool = True
    """When False, a profile's deadman button is ignored (simulation convenience)."""
    shapes: tuple[str, ...] = DEFAULT_SHAPES
    """Cycle order for next_shape / previous_shape."""
    initial_shape: str | None = None
    """Shape the swarm starts in; None means the first of `shapes`."""
    shape_lead_s: float = Field(default=1.0, ge=0.0, le=MAX_SHAPE_LEAD_S)
    """How far in the future (operator clock) a shape change takes effect, so every agent
    has received the reliable ModeCommand before the switch instant."""
    mode_retry_s: float = Field(default=1.0, gt=0.0)
    """Republish an unacknowledged ModeCommand this often (agents de-duplicate by seq)."""
    mode_give_up_s: float = Field(default=10.0, gt=0.0)
    """Stop republishing after this long and raise a warning naming the agents that never acked."""
    device_retry_s: float = Field(default=1.0, gt=0.0)
    """Reopen an unplugged input device this often."""

    @model_validator(mode="after")
    def _check_consistency(self) -> OperatorConfig:
        period_s = 1.0 / self.rate_hz
        if self.hold_after_s < 2.0 * period_s:
            raise ValueError(
                f"hold_after_s={self.hold_after_s} must cover at least two RateCommand periods "
                f"({2.0 * period_s:.3f} s at rate_hz={self.rate_hz}); otherwise one lost packet "
                "zeroes the commanded rate"
            )
        if self.operator_lost_after_s <= self.hold_after_s:
            raise ValueError("operator_lost_after_s must exceed hold_after_s")
        if not self.shapes:
            raise ValueError("shapes must list at least one shape")
        if len(set(self.shapes)) != len(self.shapes):
            raise ValueError(f"shapes has duplicates: {list(self.shapes)}")
        if self.initial_shape is not None and self.initial_shape not in self.shapes:
            raise ValueError(f"initial_shape {self.initial_shape!r} is not in shapes")
        return self

    @property
    def start_shape(self) -> str:
        """The shape in force before any shape command."""
        return self.initial_shape if self.initial_shape is not None else self.shapes[0]
