"""Mapping profiles (TOML) and the pure input → (rates, commands) mapper.

A profile binds controls to formation-parameter rates (with scale, dead zone,
expo, inversion; several bindings on one parameter add up, which is how the
reference's φ̇ = 0.2·(button4 − button5) is expressed) or to commands fired on a
press edge. The rate vector is ordered like η (ALGORITHM.md, Notation):
(φ̇, ṡ_x, ṡ_y, ṫ_x, ṫ_y).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from swarmform.config.loader import describe_validation_error
from swarmform.console.events import InputEvent

FloatArray = NDArray[np.float64]
Parameter = Literal["phi", "s_x", "s_y", "t_x", "t_y"]
PARAMETERS: tuple[Parameter, ...] = ("phi", "s_x", "s_y", "t_x", "t_y")
PARAMETER_INDEX: dict[str, int] = {p: k for k, p in enumerate(PARAMETERS)}
CommandName = Literal[
    "activate", "takeoff", "land", "hold", "resume", "next_shape", "previous_shape", "estop"
]
COMMAND_NAMES: tuple[str, ...] = (
    "activate",
    "takeoff",
    "land",
    "hold",
    "resume",
    "next_shape",
    "previous_shape",
    "estop",
)
_CONTROL_KINDS = ("axis", "button", "key")


def _check_control(value: str) -> str:
    kind, sep, rest = value.partition(":")
    if not sep or kind not in _CONTROL_KINDS or not rest:
        raise ValueError(f"control {value!r} must look like 'axis:N', 'button:N' or 'key:NAME'")
    if kind in ("axis", "button") and not rest.isdigit():
        raise ValueError(f"control {value!r}: {kind} number must be a non-negative integer")
    return value


class RateBinding(BaseModel):
    """control → scale · expo(dead_zone(±value)) added to one parameter rate."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    control: str
    parameter: Parameter
    scale: float = 1.0
    dead_zone: float = Field(default=0.0, ge=0.0, lt=1.0)
    expo: float = Field(default=0.0, ge=0.0, le=1.0)
    invert: bool = False

    @field_validator("control")
    @classmethod
    def _control_ok(cls, v: str) -> str:
        return _check_control(v)


class CommandBinding(BaseModel):
    """control → command, fired once when the control crosses `threshold` (press edge).

    For an axis, a negative threshold fires when the value goes below it, so one
    hat axis can carry next_shape (+0.5) and previous_shape (−0.5).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    control: str
    command: CommandName
    threshold: float = Field(default=0.5, ge=-1.0, le=1.0)

    @field_validator("control")
    @classmethod
    def _control_ok(cls, v: str) -> str:
        return _check_control(v)

    @field_validator("threshold")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0.0:
            raise ValueError("threshold must be non-zero (its sign gives the direction)")
        return v


class Profile(BaseModel):
    """A whole mapping profile as stored in operator/joystick/*.toml."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str = ""
    deadman: str = "none"
    """`"button:N"`, `"axis:N"` (held while above `deadman_threshold`), `"key:NAME"` or `"none"`."""
    deadman_threshold: float = Field(default=0.5, ge=-1.0, lt=1.0)
    deadman_latch: bool = False
    """Each press toggles the deadman (keyboards cannot report a key being held)."""
    rate: tuple[RateBinding, ...] = ()
    command: tuple[CommandBinding, ...] = ()

    @field_validator("deadman")
    @classmethod
    def _deadman_ok(cls, v: str) -> str:
        return v if v == "none" else _check_control(v)


class ProfileError(ValueError):
    """A profile file is unreadable or invalid; the message names the file and field."""


def load_profile(path: str | Path) -> Profile:
    """Read and validate a profile; errors name the file and each offending field."""
    p = Path(path)
    try:
        text = p.read_text()
        data = tomllib.loads(text)
    except OSError as exc:
        raise ProfileError(f"{p}: cannot read profile ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{p}: invalid TOML: {exc}") from exc
    data.setdefault("name", p.stem)
    try:
        return Profile.model_validate(data)
    except ValidationError as exc:
        raise ProfileError(describe_validation_error(exc, str(p), data, text, Profile)) from exc


def shape_axis(value: float, dead_zone: float, expo: float) -> float:
    """Dead zone with rescale, then expo: what a binding makes of a normalised value.

    |x| ≤ dz → 0, else sign(x)·(|x| − dz)/(1 − dz) so the output still reaches ±1
    at full deflection; then y = (1 − e)·x + e·x³ (fine control near centre). A value that is
    not a number is no deflection (clipping would read NaN as full deflection).
    """
    if not math.isfinite(value):
        return 0.0
    x = max(-1.0, min(1.0, value))
    if abs(x) <= dead_zone:
        return 0.0
    x = math.copysign((abs(x) - dead_zone) / (1.0 - dead_zone), x)
    return (1.0 - expo) * x + expo * x**3


@dataclass(frozen=True)
class MapperOutput:
    """What the operator is asking for right now."""

    rate: FloatArray
    """(5,) commanded η̇ after the deadman (zero while it is released)."""
    raw_rate: FloatArray
    """(5,) what the sticks ask for ignoring the deadman (for display)."""
    deadman_held: bool
    commands: tuple[str, ...]
    """Commands fired by the events just applied, in order."""


class InputMapper:
    """Keeps the latest value of every control and turns them into rates and commands.

    Pure state machine: no I/O, no clock. `reset()` is called when the device is
    lost so rates go to zero and no stale press survives a reconnect.
    """

    def __init__(self, profile: Profile, deadman_required: bool = True) -> None:
        if deadman_required and profile.deadman == "none":
            raise ProfileError(
                f"profile {profile.name!r} has no deadman but operator.deadman_required is true: "
                'set deadman = "button:N" in the profile or deadman_required = false'
            )
        self.profile = profile
        self._use_deadman = deadman_required and profile.deadman != "none"
        self._values: dict[str, float] = {}
        self._latched = False

    @property
    def uses_deadman(self) -> bool:
        """Rates need the deadman (the profile has one and the config requires it)."""
        return self._use_deadman

    @property
    def values(self) -> dict[str, float]:
        """Latest value per control (stick positions for the status display)."""
        return dict(self._values)

    def reset(self) -> None:
        self._values.clear()
        self._latched = False

    def _deadman_held(self) -> bool:
        if not self._use_deadman:
            return True
        if self.profile.deadman_latch:
            return self._latched
        value = self._values.get(self.profile.deadman, 0.0)
        if self.profile.deadman.startswith("axis:"):
            return value > self.profile.deadman_threshold
        return value >= 0.5

    def apply(self, events: list[InputEvent]) -> MapperOutput:
        """Apply events in order; commands fire on crossings, never on initial state dumps."""
        fired: list[str] = []
        for ev in events:
            before = self._values.get(ev.control, 0.0)
            self._values[ev.control] = ev.value
            if ev.initial:
                continue
            if (
                self.profile.deadman_latch
                and ev.control == self.profile.deadman
                and before < 0.5 <= ev.value
            ):
                self._latched = not self._latched
            for b in self.profile.command:
                if b.control != ev.control:
                    continue
                t = b.threshold
                crossed = (before < t <= ev.value) if t > 0 else (before > t >= ev.value)
                if crossed:
                    fired.append(b.command)
        return self.output(tuple(fired))

    def output(self, commands: tuple[str, ...] = ()) -> MapperOutput:
        raw = np.zeros(5)
        for b in self.profile.rate:
            v = shape_axis(self._values.get(b.control, 0.0), b.dead_zone, b.expo)
            raw[PARAMETER_INDEX[b.parameter]] += (-b.scale if b.invert else b.scale) * v
        held = self._deadman_held()
        rate = raw.copy() if held else np.zeros(5)
        return MapperOutput(rate=rate, raw_rate=raw, deadman_held=held, commands=commands)
