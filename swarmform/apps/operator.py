"""`swarmform operator`: the operator console (TUI or headless, live input or a script).

Live:      swarmform operator --config swarm.toml [--device js:/dev/input/js0] [--profile P]
Headless:  swarmform operator --config swarm.toml --headless --script steps.toml --duration 30
Record:    ... --record session.toml   (same format as --script, so it replays)
Devices:   swarmform operator --list-devices

Exit code 0 on normal end, SIGINT or SIGTERM (the session is closed first: a
final zero-rate, deadman-released RateCommand is sent so agents stop at once).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import numpy as np
from numpy.typing import NDArray

from swarmform.config.network import NetworkConfig
from swarmform.config.operator import OperatorConfig
from swarmform.console.commands import session_seq_base
from swarmform.console.devices import (
    KeyboardDevice,
    MissingExtraError,
    list_devices,
    open_device,
)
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
from swarmform.console.session import OperatorSession, run_loop
from swarmform.console.status import SwarmStatus
from swarmform.runtime.clock import WallClock

FloatArray = NDArray[np.float64]
REPO_ROOT = Path(__file__).resolve().parents[2]
KEYBOARD_PROFILE = "operator/joystick/keyboard.toml"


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


def settings_from_args(args: argparse.Namespace) -> OperatorSettings:
    """The one place that knows the swarm config's layout (re-point here if it changes).

    Flags override the file: --swarm, --connect, --listen, --mode, --rate-hz.
    """
    swarm_name = "swarm"
    network = NetworkConfig()
    operator = OperatorConfig()
    agent_ids: tuple[str, ...] = ()
    initial_shape: str | None = None
    steps: tuple[ScriptStep, ...] = ()
    duration_s: float | None = None
    if args.config is not None:
        from swarmform.config import load_config

        cfg = load_config(args.config)
        swarm_name = cfg.swarm.name
        network = cfg.network
        operator = cfg.operator
        agent_ids = tuple(cfg.swarm.agent_ids)
        initial_shape = cfg.swarm.shape
        if cfg.scenario is not None:
            duration_s = cfg.scenario.duration_s
            steps = tuple(steps_from_config(cfg.scenario.step))
    if args.swarm is not None:
        swarm_name = args.swarm
    net_update: dict[str, object] = {}
    if args.connect:
        net_update["connect"] = list(args.connect)
    if args.listen:
        net_update["listen"] = list(args.listen)
    if args.mode is not None:
        net_update["mode"] = args.mode
    if net_update:
        network = NetworkConfig.model_validate({**network.model_dump(), **net_update})
    op_update: dict[str, object] = {}
    if args.rate_hz is not None:
        op_update["rate_hz"] = args.rate_hz
    if args.profile is not None:
        op_update["profile"] = args.profile
    if args.no_deadman:
        op_update["deadman_required"] = False
    if op_update:
        operator = OperatorConfig.model_validate({**operator.model_dump(), **op_update})
    return OperatorSettings(
        swarm_name, network, operator, agent_ids, initial_shape, steps, duration_s
    )


def _array(values: tuple[float, ...]) -> FloatArray:
    return np.array(values, dtype=np.float64)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="swarm config TOML (swarm name, network, [operator])")
    parser.add_argument("--swarm", help="swarm name (overrides the config)")
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (peer mode)",
    )
    parser.add_argument("--mode", choices=("peer", "client"), help="Zenoh session mode")
    parser.add_argument("--headless", action="store_true", help="no TUI")
    parser.add_argument(
        "--script",
        help="play a command script (TOML or CSV); with --headless "
        "and no --script the config's [scenario] steps are played",
    )
    parser.add_argument("--record", help="record the operator's actions to FILE (.toml or .csv)")
    parser.add_argument("--duration", type=float, metavar="S", help="end after S seconds")
    parser.add_argument(
        "--device",
        help="input: js:/dev/input/js0, evdev:/dev/input/event3, "
        "sdl:0, keyboard, none (default: keyboard in the TUI, none headless)",
    )
    parser.add_argument("--profile", help="mapping profile TOML (overrides operator.profile)")
    parser.add_argument(
        "--no-deadman", action="store_true", help="ignore the profile's deadman (simulation only)"
    )
    parser.add_argument("--rate-hz", type=float, help="RateCommand rate (overrides the config)")
    parser.add_argument("--sender-id", default="operator", help="sender id on the wire")
    parser.add_argument("--list-devices", action="store_true", help="list input devices and exit")


def _resolve_path(path: str) -> Path:
    """Relative paths: the working directory first, then the repository root."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    alt = REPO_ROOT / p
    return alt if alt.exists() else p


def run(args: argparse.Namespace) -> int:
    if args.list_devices:
        for dev in list_devices():
            print(f"{dev.spec:<28} {dev.description}")
        return 0
    try:
        settings = settings_from_args(args)
    except (ValueError, OSError) as exc:  # ConfigError and pydantic errors are ValueErrors
        print(f"swarmform operator: {exc}", file=sys.stderr)
        return 2
    cfg = settings.operator
    device_spec = (
        args.device if args.device is not None else ("none" if args.headless else "keyboard")
    )
    device: InputDevice | None = None
    mapper: InputMapper | None = None
    try:
        if device_spec != "none":
            device = open_device(device_spec, cfg.device_retry_s)
            profile_path = cfg.profile
            if device_spec == "keyboard" and args.profile is None:
                profile_path = KEYBOARD_PROFILE
            mapper = InputMapper(load_profile(_resolve_path(profile_path)), cfg.deadman_required)
        script_steps: list[ScriptStep] | None = None
        if args.script is not None:
            script_steps = load_script(args.script)
        elif args.headless and settings.scenario_steps:
            script_steps = list(settings.scenario_steps)
    except (ProfileError, ScriptError, MissingExtraError, ValueError) as exc:
        print(f"swarmform operator: {exc}", file=sys.stderr)
        return 2
    duration_s = args.duration
    if duration_s is None and args.script is None and script_steps is not None:
        duration_s = settings.scenario_duration_s

    from swarmform.transport.bus import Bus

    clock = WallClock()
    status = SwarmStatus(settings.agent_ids)
    try:
        bus = Bus(settings.network, swarm=settings.swarm_name, node_id=args.sender_id)
    except Exception as exc:  # zenoh.ZError: no router, bad endpoint
        print(f"swarmform operator: cannot open Zenoh session: {exc}", file=sys.stderr)
        return 3
    stop = threading.Event()
    try:
        bus.subscribe_states(lambda m: status.on_state(m, clock.now_s()))
        bus.subscribe_telemetry(lambda m: status.on_telemetry(m, clock.now_s()))
        bus.subscribe_liveliness(lambda a, alive: status.on_liveliness(a, alive, clock.now_s()))
        start_s = clock.now_s()
        session = OperatorSession(
            cfg,
            bus.publish,
            status,
            session_seq_base(time.time()),
            sender_id=args.sender_id,
            device=device,
            mapper=mapper,
            script=None if script_steps is None else ScriptPlayer(script_steps, start_s),
            recorder=None if args.record is None else Recorder(start_s),
            initial_shape=settings.initial_shape,
        )
        end_s = None if duration_s is None else start_s + duration_s

        def on_signal(signum: int, frame: FrameType | None) -> None:
            del signum, frame
            stop.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if args.headless:
                run_loop(session, clock, stop, end_s)
            else:
                _run_tui(session, status, clock, stop, end_s, settings.swarm_name, device)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            session.close(clock.now_s())
            if session.recorder is not None and args.record is not None:
                session.recorder.dump(args.record)
    finally:
        bus.close()
    return 0


def _run_tui(
    session: OperatorSession,
    status: SwarmStatus,
    clock: WallClock,
    stop: threading.Event,
    end_s: float | None,
    swarm_name: str,
    device: InputDevice | None,
) -> None:
    from swarmform.console.tui import OperatorApp

    def loop_then_stop() -> None:
        try:
            run_loop(session, clock, stop, end_s)
        finally:
            stop.set()  # --duration elapsed: the TUI's refresh timer sees it and exits

    loop = threading.Thread(target=loop_then_stop, name="operator-loop", daemon=True)
    keyboard = device if isinstance(device, KeyboardDevice) else None
    app = OperatorApp(status, clock.now_s, swarm_name, keyboard=keyboard, stop=stop)
    loop.start()
    try:
        app.run()
    finally:
        stop.set()
        loop.join(timeout=2.0)


def main() -> int:
    parser = argparse.ArgumentParser(prog="swarmform operator", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    sys.exit(main())
