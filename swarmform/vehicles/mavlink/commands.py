"""COMMAND_LONG with COMMAND_ACK tracking: retries on silence, clear errors on refusal.

MAVLink's command protocol: the sender repeats a COMMAND_LONG (incrementing `confirmation`) until a
COMMAND_ACK for that `command` arrives or it gives up. MAV_RESULT_ACCEPTED finishes it,
MAV_RESULT_IN_PROGRESS extends the deadline, MAV_RESULT_TEMPORARILY_REJECTED is retried like a
timeout (the vehicle may be ready a moment later), and DENIED / FAILED / UNSUPPORTED / CANCELLED are
final refusals reported as `VehicleCommandError`. Time comes from the caller (`now_s`), never the
system clock, so the tracker is unit-testable with a manual clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

RESULT_NAMES: dict[int, str] = {
    int(value): entry.name for value, entry in mavlink2.enums["MAV_RESULT"].items()
}

Params = tuple[float, float, float, float, float, float, float]


class VehicleCommandError(Exception):
    """A command the autopilot refused or never acknowledged."""

    def __init__(self, message: str, *, command_name: str, result: int | None) -> None:
        super().__init__(message)
        self.command_name = command_name
        self.result = result


@dataclass(frozen=True)
class CommandOutcome:
    """How a tracked command ended."""

    name: str
    command: int
    accepted: bool
    result: int | None
    error: VehicleCommandError | None = None


@dataclass
class _Pending:
    name: str
    command: int
    params: Params
    attempts: int
    deadline_s: float


SendCommand = Callable[[int, Params, int], None]
"""send(command, params, confirmation) puts one COMMAND_LONG on the wire."""


class CommandTracker:
    """At most one command in flight (the flight sequence is sequential by nature)."""

    def __init__(
        self,
        send: SendCommand,
        *,
        timeout_s: float,
        retries: int,
        autopilot_name: Callable[[], str],
        hint: Callable[[str, int | None], str],
    ) -> None:
        self._send = send
        self._timeout_s = timeout_s
        self._retries = retries
        self._autopilot_name = autopilot_name
        self._hint = hint
        self._pending: _Pending | None = None
        self.sent = 0
        self.retried = 0

    @property
    def pending_name(self) -> str | None:
        return None if self._pending is None else self._pending.name

    def submit(self, name: str, command: int, params: Params, now_s: float) -> None:
        """Send a command now, abandoning any previous one still in flight."""
        self._pending = _Pending(name, command, params, 1, now_s + self._timeout_s)
        self._send(command, params, 0)
        self.sent += 1

    def cancel(self) -> None:
        self._pending = None

    def on_ack(self, command: int, result: int, now_s: float) -> CommandOutcome | None:
        """Feed a COMMAND_ACK; returns the outcome when it settles the pending command."""
        pending = self._pending
        if pending is None or command != pending.command:
            return None
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            self._pending = None
            return CommandOutcome(pending.name, command, True, result)
        if result == mavlink2.MAV_RESULT_IN_PROGRESS:
            pending.deadline_s = now_s + self._timeout_s
            return None
        if result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED and pending.attempts <= self._retries:
            pending.deadline_s = min(pending.deadline_s, now_s + 0.5 * self._timeout_s)
            return None
        self._pending = None
        return self._refusal(pending, result)

    def poll(self, now_s: float) -> CommandOutcome | None:
        """Resend on timeout; give up after `retries` resends."""
        pending = self._pending
        if pending is None or now_s < pending.deadline_s:
            return None
        if pending.attempts > self._retries:
            self._pending = None
            return self._refusal(pending, None)
        self._send(pending.command, pending.params, pending.attempts)
        pending.attempts += 1
        pending.deadline_s = now_s + self._timeout_s
        self.sent += 1
        self.retried += 1
        return None

    def _refusal(self, pending: _Pending, result: int | None) -> CommandOutcome:
        who = self._autopilot_name()
        hint = self._hint(pending.name, result)
        if result is None:
            text = (
                f"{pending.name} not acknowledged by {who}: no COMMAND_ACK after "
                f"{pending.attempts} attempts of {self._timeout_s:g} s"
            )
        else:
            text = f"{pending.name} refused by {who}: {RESULT_NAMES.get(result, str(result))}"
        if hint:
            text += f" ({hint})"
        error = VehicleCommandError(text, command_name=pending.name, result=result)
        return CommandOutcome(pending.name, pending.command, False, result, error)
