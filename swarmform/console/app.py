"""The operator console as a program: its settings, its input, and its run (TUI or headless).

`swarmform operator` (apps/operator.py) only parses arguments into these calls:
`load_settings` (the swarm config, overridden by flags), `prepare_input` (device + mapping
profile, or the script to play, and for how long) and `run_console` (bus, session, loop, TUI).
Errors a user can fix are raised as `ConsoleError` with a message naming what was wrong.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from swarmform.config.models import SwarmformConfig
from swarmform.config.network import NetworkConfig
from swarmform.config.operator import OperatorConfig
from swarmform.console.commands import SlotPlanner, session_seq_base
from swarmform.console.devices import KeyboardDevice, MissingExtraError, open_device
from swarmform.console.events import InputDevice
from swarmform.console.mapping import InputMapper, ProfileError, load_profile
from swarmform.console.script import (
    Recorder,
    ScriptError,
    ScriptPlayer,
    ScriptStep,
    load_script,
    steps_from_config,
)
from swarmform.console.session import OperatorSession, run_loop, settle_loop
from swarmform.console.status import SwarmStatus
from swarmform.runtime.clock import WallClock

if TYPE_CHECKING:
    import zenoh

REPO_ROOT = Path(__file__).resolve().parents[2]
KEYBOARD_PROFILE = "operator/joystick/keyboard.toml"
EXIT_BAD_INPUT = 2
EXIT_NO_ZENOH = 3
SETTING_FLAGS = ("swarm", "mode", "connect", "listen", "rate_hz", "profile", "no_deadman")
"""The `load_settings` keywords, named as the command-line flags that set them."""


class ConsoleError(ValueError):
    """A setting, profile, script or device the console cannot use; the message says why."""


@dataclass(frozen=True)
class OperatorSettings:
    """Everything the console needs from the swarm config (or from flags without one)."""

    swarm_name: str
    network: NetworkConfig
    operator: OperatorConfig
    agent_ids: tuple[str, ...]
    initial_shape: str | None
    scenario_steps: tuple[ScriptStep, ...]
    scenario_duration_s: float | None
    slots: SlotPlanner | None = None
    """The swarm's geometry for shape commands' slot assignments (None without a config)."""


def load_settings(
    config_path: str | None,
    *,
    swarm: str | None = None,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    rate_hz: float | None = None,
    profile: str | None = None,
    no_deadman: bool = False,
) -> OperatorSettings:
    """The one place that knows the swarm config's layout (re-point here if it changes).

    Flags override the file: swarm, connect, listen, mode, rate_hz, profile, no_deadman.
    Raises ValueError (ConfigError, pydantic) or OSError for a config that cannot be used.
    """
    swarm_name = "swarm"
    network = NetworkConfig()
    operator = OperatorConfig()
    agent_ids: tuple[str, ...] = ()
    initial_shape: str | None = None
    steps: tuple[ScriptStep, ...] = ()
    duration_s: float | None = None
    slots: SlotPlanner | None = None
    if config_path is not None:
        from swarmform.config import load_config

        base = settings_from_config(load_config(config_path))
        swarm_name, network, operator = base.swarm_name, base.network, base.operator
        agent_ids, initial_shape = base.agent_ids, base.initial_shape
        steps, duration_s = base.scenario_steps, base.scenario_duration_s
        slots = base.slots
    if swarm is not None:
        swarm_name = swarm
    net_update: dict[str, object] = {}
    if connect:
        net_update["connect"] = list(connect)
    if listen:
        net_update["listen"] = list(listen)
    if mode is not None:
        net_update["mode"] = mode
    if net_update:
        network = NetworkConfig.model_validate({**network.model_dump(), **net_update})
    op_update: dict[str, object] = {}
    if rate_hz is not None:
        op_update["rate_hz"] = rate_hz
    if profile is not None:
        op_update["profile"] = profile
    if no_deadman:
        op_update["deadman_required"] = False
    if op_update:
        operator = OperatorConfig.model_validate({**operator.model_dump(), **op_update})
    return OperatorSettings(
        swarm_name, network, operator, agent_ids, initial_shape, steps, duration_s, slots
    )


def settings_from_config(
    cfg: SwarmformConfig, network: NetworkConfig | None = None
) -> OperatorSettings:
    """The console's settings from a loaded config (`network`: instead of its [network], e.g.
    the launcher's observer network)."""
    steps: tuple[ScriptStep, ...] = ()
    duration_s: float | None = None
    if cfg.scenario is not None:
        duration_s = cfg.scenario.duration_s
        steps = tuple(steps_from_config(cfg.scenario.step))
    return OperatorSettings(
        cfg.swarm.name,
        cfg.network if network is None else network,
        cfg.operator,
        tuple(cfg.swarm.agent_ids),
        cfg.swarm.shape,
        steps,
        duration_s,
        SlotPlanner.from_config(cfg),
    )


def resolve_path(path: str) -> Path:
    """Relative paths: the working directory first, then the repository root."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    alt = REPO_ROOT / p
    return alt if alt.exists() else p


def open_input(
    device_spec: str, operator: OperatorConfig, profile_override: str | None = None
) -> tuple[InputDevice | None, InputMapper | None]:
    """The input device and its mapper (none for "none"); the keyboard gets its own profile
    unless one is given. Raises ConsoleError."""
    if device_spec == "none":
        return None, None
    try:
        device = open_device(device_spec, operator.device_retry_s)
        profile_path = operator.profile
        if device_spec == "keyboard" and profile_override is None:
            profile_path = KEYBOARD_PROFILE
        mapper = InputMapper(load_profile(resolve_path(profile_path)), operator.deadman_required)
    except (ProfileError, MissingExtraError, ValueError) as exc:
        raise ConsoleError(str(exc)) from exc
    return device, mapper


def script_steps(
    settings: OperatorSettings, script: str | None, headless: bool
) -> list[ScriptStep] | None:
    """What to play: the `--script` file, else (headless) the config's scenario steps."""
    try:
        if script is not None:
            return load_script(script)
    except (ScriptError, ValueError) as exc:
        raise ConsoleError(str(exc)) from exc
    if headless and settings.scenario_steps:
        return list(settings.scenario_steps)
    return None


@dataclass(frozen=True)
class ConsoleInput:
    """Where the operator's input comes from, and how long the session runs (None: until
    stopped)."""

    device: InputDevice | None = None
    mapper: InputMapper | None = None
    steps: list[ScriptStep] | None = None
    duration_s: float | None = None


def prepare_input(
    settings: OperatorSettings,
    device_spec: str | None,
    profile: str | None,
    script: str | None,
    headless: bool,
    duration_s: float | None,
) -> ConsoleInput:
    """The device (default: the keyboard in the TUI, none headless) and the script; a played
    config scenario lasts its `duration_s` unless `duration_s` is given. Raises ConsoleError."""
    if device_spec is None:
        device_spec = "none" if headless else "keyboard"
    device, mapper = open_input(device_spec, settings.operator, profile)
    steps = script_steps(settings, script, headless)
    if duration_s is None and script is None and steps is not None:
        duration_s = settings.scenario_duration_s
    return ConsoleInput(device, mapper, steps, duration_s)


def run_console(
    settings: OperatorSettings,
    console: ConsoleInput,
    headless: bool,
    sender_id: str = "operator",
    record_path: str | None = None,
    external_warnings: Callable[[], list[str]] | None = None,
    title: str | None = None,
    bus_network: NetworkConfig | zenoh.Config | None = None,
) -> int:
    """Open the bus, run the session until SIGINT/SIGTERM or its duration; the exit code.

    The session is closed first on the way out: a final zero-rate, deadman-released
    RateCommand is sent so agents stop at once. `external_warnings` and `title` let a program
    that embeds the console (the launcher) add its own warnings and name the window;
    `bus_network` is what the bus opens instead of `settings.network` (a secured operator's
    zenoh.Config, `swarmform.security`).
    """
    from swarmform.transport.bus import Bus

    clock = WallClock()
    status = SwarmStatus(settings.agent_ids)
    if settings.slots is not None:
        settings.slots.load_solver()  # not in the first shape command, whose lead it would eat
    try:
        bus = Bus(
            settings.network if bus_network is None else bus_network,
            swarm=settings.swarm_name,
            node_id=sender_id,
            members=settings.agent_ids or None,
        )
    except Exception as exc:  # zenoh.ZError: no router, bad endpoint
        print(f"swarmform operator: cannot open Zenoh session: {exc}", file=sys.stderr)
        return EXIT_NO_ZENOH
    stop = threading.Event()
    try:
        bus.subscribe_states(lambda m: status.on_state(m, clock.now_s()))
        bus.subscribe_telemetry(lambda m: status.on_telemetry(m, clock.now_s()))
        bus.subscribe_liveliness(lambda a, alive: status.on_liveliness(a, alive, clock.now_s()))
        start_s = clock.now_s()
        session = OperatorSession(
            settings.operator,
            bus.publish,
            status,
            session_seq_base(time.time()),
            sender_id=sender_id,
            device=console.device,
            mapper=console.mapper,
            script=None if console.steps is None else ScriptPlayer(console.steps, start_s),
            recorder=None if record_path is None else Recorder(start_s),
            initial_shape=settings.initial_shape,
            external_warnings=external_warnings,
            slots=settings.slots,
            clock=clock,
        )
        end_s = None if console.duration_s is None else start_s + console.duration_s

        def on_signal(signum: int, frame: FrameType | None) -> None:
            del signum, frame
            stop.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if headless:
                run_loop(session, clock, stop, end_s)
                settle_loop(session, clock, stop)  # a last command is acknowledged first
            else:
                _run_tui(session, status, clock, stop, end_s, settings, console, title)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            session.close(clock.now_s())
            if session.recorder is not None and record_path is not None:
                session.recorder.dump(record_path)
    finally:
        bus.close()
    return 0


def _run_tui(
    session: OperatorSession,
    status: SwarmStatus,
    clock: WallClock,
    stop: threading.Event,
    end_s: float | None,
    settings: OperatorSettings,
    console: ConsoleInput,
    title: str | None,
) -> None:
    from swarmform.console.tui import OperatorApp

    def loop_then_stop() -> None:
        try:
            run_loop(session, clock, stop, end_s)
            settle_loop(session, clock, stop)
        finally:
            stop.set()  # --duration elapsed: the TUI's refresh timer sees it and exits

    loop = threading.Thread(target=loop_then_stop, name="operator-loop", daemon=True)
    keyboard = console.device if isinstance(console.device, KeyboardDevice) else None
    mapper = console.mapper
    app = OperatorApp(
        status,
        clock.now_s,
        settings.swarm_name,
        keyboard=keyboard,
        stop=stop,
        profile=None if mapper is None else mapper.profile,
        deadman_required=mapper is not None and mapper.uses_deadman,
        title=title,
    )
    loop.start()
    try:
        app.run()
    finally:
        stop.set()
        loop.join(timeout=2.0)
