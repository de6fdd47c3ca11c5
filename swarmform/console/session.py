"""The operator's control loop: input/script → RateCommand stream + reliable ModeCommands.

`OperatorSession.tick(now_s)` is one fixed-rate cycle and does no I/O of its
own: it polls the device it was given, and hands every message to a `publish`
callable (the Bus in production, a list in tests). Acknowledgements are
pulled from `SwarmStatus` (fed by telemetry on Zenoh threads) rather than
pushed into the session, so the session itself is touched by one thread only.

Commands from the operator's device go through `request`, which asks for a confirmation
before an `activate` after a land (the same control again within CONFIRM_WINDOW_S): drones
still descending would resume formation flight at once, and landed ones only after a new
`takeoff`, which is rarely what a stray press meant. Scripts call `command` directly.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import cast

import numpy as np
from numpy.typing import NDArray

from swarmform.config.operator import OperatorConfig
from swarmform.console.commands import (
    ModeSender,
    RateSender,
    ShapeCycle,
    SlotPlanner,
    short_seq,
)
from swarmform.console.events import InputDevice
from swarmform.console.legend import command_keys, deadman_hint
from swarmform.console.mapping import InputMapper
from swarmform.console.script import Recorder, ScriptPlayer
from swarmform.console.status import GROUND_MODES, OperatorView, SwarmStatus
from swarmform.runtime.clock import Clock
from swarmform.runtime.loop import run_periodic
from swarmform.transport.messages import Message, ModeCommand, ModeCommandName

FloatArray = NDArray[np.float64]
Publish = Callable[[Message], None]
CONFIRM_WINDOW_S = 3.0
"""A second `activate` within this time confirms the first (after a land)."""


class OperatorSession:
    """One operator console session (sender side of the operator link)."""

    def __init__(
        self,
        config: OperatorConfig,
        publish: Publish,
        status: SwarmStatus,
        seq_base: int,
        *,
        sender_id: str = "operator",
        device: InputDevice | None = None,
        mapper: InputMapper | None = None,
        script: ScriptPlayer | None = None,
        recorder: Recorder | None = None,
        initial_shape: str | None = None,
        external_warnings: Callable[[], list[str]] | None = None,
        slots: SlotPlanner | None = None,
        clock: Clock | None = None,
    ) -> None:
        """`external_warnings`: lines the console's owner wants shown beside the swarm's own
        (the launcher reports children that exited), polled every tick. `slots`: the swarm's
        geometry, for the slot assignment every shape command carries (without it a shape
        command has none, and agents refuse it). `clock`: read again once a shape command's
        slots are planned, so that its send and effective times are stamped when it is sent
        (without it: the `now_s` the command was asked for)."""
        if (device is None) != (mapper is None):
            raise ValueError("a device needs a mapper and vice versa")
        self.config = config
        self._publish = publish
        self.status = status
        self.device = device
        self.mapper = mapper
        self.script = script
        self.recorder = recorder
        self.rates = RateSender(sender_id, seq_base)
        self.modes = ModeSender(sender_id, seq_base, config)
        start = initial_shape if initial_shape in config.shapes else config.start_shape
        assert start is not None
        self.shapes = ShapeCycle(config.shapes, start)
        self.last_rate: FloatArray = np.zeros(5)
        self.last_deadman = False
        self.last_command: str | None = None
        self.publish_errors = 0
        self.slots = slots
        self._clock = clock
        self.shape_warnings: list[str] = []
        self._was_connected = True
        self._external_warnings = external_warnings
        self._confirm_until_s: float | None = None
        self.prompt: str | None = None
        self._hint = None if mapper is None else deadman_hint(mapper.profile, mapper.uses_deadman)

    # ------------------------------------------------------------------ commands
    def command(self, name: str, now_s: float, shape: str | None = None) -> ModeCommand:
        """Issue a command now. next_shape / previous_shape / shape become a "shape" command."""
        if name in ("next_shape", "previous_shape"):
            shape = self.shapes.step(1 if name == "next_shape" else -1)
            wire: ModeCommandName = "shape"
        elif name == "shape":
            if shape is None:
                raise ValueError("shape command needs a shape")
            shape = self.shapes.set(shape)
            wire = "shape"
        else:
            wire = cast(ModeCommandName, name)
            shape = None
        assignment: tuple[int, ...] | None = None
        if wire == "shape" and shape is not None:
            if self.slots is None:
                self.shape_warnings = [
                    f"shape {shape}: no swarm geometry (start the console with the swarm "
                    "config), agents will refuse it"
                ]
            else:
                assignment = self.slots.assignment(shape, self.status.mean_scale())
                self.slots.commit(shape, assignment)
                if self._clock is not None:
                    # the planning took time: the lead counts from the send, not the request
                    now_s = max(now_s, self._clock.now_s())
        msg = self.modes.issue(wire, now_s, shape, assignment)
        self._send(msg)
        self.last_command = f"{short_seq(msg.seq)} {wire}" + (f" {shape}" if shape else "")
        if self.recorder is not None:
            self.recorder.command(now_s, wire, shape)
        return msg

    def request(self, name: str, now_s: float) -> ModeCommand | None:
        """A command asked for on the operator's device; None while it awaits confirmation."""
        pending = self._confirm_until_s is not None and now_s <= self._confirm_until_s
        if name == "activate" and not pending and self._after_land():
            self._confirm_until_s = now_s + CONFIRM_WINDOW_S
            profile = None if self.mapper is None else self.mapper.profile
            again = command_keys(profile, "activate") or "activate"
            takeoff = command_keys(profile, "takeoff") or "takeoff"
            self.prompt = (
                f"activate after land? press {again} again within {CONFIRM_WINDOW_S:g} s "
                f"to confirm: drones still landing resume formation flight at once, "
                f"landed ones fly only after {takeoff} (take off)"
            )
            return None
        self._confirm_until_s = None
        self.prompt = None
        return self.command(name, now_s)

    def _after_land(self) -> bool:
        last = self.modes.last_issued
        if last is not None and last.command == "land":
            return True
        return any(mode in GROUND_MODES for mode in self.status.modes().values())

    def _send(self, msg: Message) -> None:
        try:
            self._publish(msg)
        except Exception:  # a closed/broken session must not kill the loop; visible in status
            self.publish_errors += 1

    # ------------------------------------------------------------------ loop
    def tick(self, now_s: float) -> None:
        """One cycle: read input, fire commands, publish the rate, retry unacked commands."""
        rate = np.zeros(5)
        deadman = False
        raw = np.zeros(5)
        device_warning: str | None = None
        if self.device is not None and self.mapper is not None:
            events = self.device.poll(now_s)
            if not self.device.connected:
                if self._was_connected:
                    self.mapper.reset()
                device_warning = self.device.warning or f"{self.device.name} disconnected"
                out = self.mapper.output()
                self._was_connected = False
            else:
                self._was_connected = True
                out = self.mapper.apply(events)
                for name in out.commands:
                    self.request(name, now_s)
                rate, deadman, raw = out.rate, out.deadman_held, out.raw_rate
        if self.script is not None:
            for step in self.script.advance(now_s):
                if step.command is not None:
                    self.command(step.command, now_s, step.shape)
            rate, deadman, raw = self.script.rate.copy(), self.script.deadman, self.script.rate
            if not deadman:
                rate = np.zeros(5)
        if self._confirm_until_s is not None and now_s > self._confirm_until_s:
            self._confirm_until_s = None
            self.prompt = None
        self.last_rate, self.last_deadman = rate, deadman
        self._send(self.rates.make(rate, deadman, now_s))
        if self.recorder is not None:
            self.recorder.rate(now_s, rate, deadman)

        live = self._retry_unacked(now_s)
        warnings = self.modes.warnings(live, now_s)
        if self.publish_errors:
            warnings.append(f"publish failed {self.publish_errors} times")
        warnings.extend(self.shape_warnings)
        if self._external_warnings is not None:
            warnings.extend(self._external_warnings())
        asking = self.script is None and not deadman and bool(np.any(raw != 0.0))
        self.status.set_operator(
            OperatorView(
                shape=self.shapes.current,
                commanded_rate=tuple(float(x) for x in rate),
                raw_rate=tuple(float(x) for x in raw),
                deadman_held=deadman,
                controls={} if self.mapper is None else self.mapper.values,
                device="script" if self.device is None else self.device.name,
                device_connected=True if self.device is None else self.device.connected,
                device_warning=device_warning,
                last_command=self.last_command,
                unacked=tuple(
                    f"{short_seq(m.seq)} {m.command}: {', '.join(missing)}"
                    for m, missing in self.modes.unacked(live)
                ),
                last_mode_seq=None
                if self.modes.last_issued is None
                else self.modes.last_issued.seq,
                script=None
                if self.script is None
                else ("finished" if self.script.finished else "playing"),
                prompt=self.prompt,
                hint=self._hint if asking else None,
            ),
            warnings,
        )

    def settle(self, now_s: float) -> bool:
        """One cycle after the session's end (`--duration`): the stick released (zero rate,
        deadman off) and the unacknowledged mode commands retried, so a script's last
        command (a `land`) is not lost with the console; True while one is still retried
        (at most `mode_give_up_s` after it was issued)."""
        self.last_rate, self.last_deadman = np.zeros(5), False
        self._send(self.rates.make(np.zeros(5), False, now_s))
        return self.modes.retrying(self._retry_unacked(now_s), now_s)

    def _retry_unacked(self, now_s: float) -> list[str]:
        """Take the agents' acknowledgements and republish what is due; the live agents."""
        for agent_id, seqs in self.status.acked_seqs().items():
            self.modes.on_ack(agent_id, seqs)
        live = self.status.live_agents()
        for msg in self.modes.retries_due(now_s, live):
            self._send(msg)
        return live

    def close(self, now_s: float) -> None:
        """Tell the swarm the stick is released (zero rate, deadman off) before going away,
        so agents stop now instead of after hold_after_s."""
        self._send(self.rates.make(np.zeros(5), False, now_s))
        if self.device is not None:
            self.device.close()


def run_loop(
    session: OperatorSession,
    clock: Clock,
    stop: threading.Event,
    end_s: float | None = None,
) -> None:
    """Tick at config.rate_hz until `stop` is set or `end_s` (clock time) is reached.

    The process-wide deadline scheduler (`runtime.loop.run_periodic`): tick k at t0 + k·period,
    so the mean rate does not drift with the tick's own duration, and an overrun skips the
    slots it ran into instead of bursting to catch up.
    """
    duration_s = None if end_s is None else end_s - clock.now_s()
    run_periodic(clock, 1.0 / session.config.rate_hz, session.tick, stop, duration_s)


def settle_loop(session: OperatorSession, clock: Clock, stop: threading.Event) -> None:
    """After the session's end: `OperatorSession.settle` at config.rate_hz until every live
    agent acknowledged the outstanding mode commands, the console gave up on them
    (`mode_give_up_s`) or `stop` is set."""
    done = threading.Event()

    def tick(now_s: float) -> None:
        if stop.is_set() or not session.settle(now_s):
            done.set()

    config = session.config
    run_periodic(clock, 1.0 / config.rate_hz, tick, done, config.mode_give_up_s)
