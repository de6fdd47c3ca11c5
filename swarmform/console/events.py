"""The one event type every input backend produces.

Controls are named by strings (`"axis:0"`, `"button:4"`, `"key:w"`) so that a
profile, a deadman setting and a recording can all refer to a control the same
way whatever backend produced it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

EventKind = Literal["axis", "button", "key"]


@dataclass(frozen=True)
class InputEvent:
    """A control changed value.

    `value` is normalised: axes in [-1, 1], buttons and keys 0.0 or 1.0.
    `initial` marks the state dump a device sends when opened (Linux js
    `JS_EVENT_INIT`): it updates positions but must never fire a command edge.
    """

    time_s: float
    kind: EventKind
    control: str
    value: float
    initial: bool = False


class InputDevice(Protocol):
    """A source of InputEvents polled by the control loop (never blocks).

    `poll` also drives reconnection: a disconnected device retries opening its
    path on the injected clock, so no background thread is needed.
    """

    @property
    def name(self) -> str: ...

    @property
    def connected(self) -> bool: ...

    @property
    def warning(self) -> str | None: ...

    def poll(self, now_s: float) -> list[InputEvent]: ...

    def close(self) -> None: ...


def control_name(kind: EventKind, number: int | str) -> str:
    """The canonical control string (`axis:3`, `button:0`, `key:space`)."""
    return f"{kind}:{number}"
