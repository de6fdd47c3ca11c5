"""The launcher's checks before anything starts, and what its status board makes of a run:
the table, the plain lines, and the reason a run did not pass."""

from __future__ import annotations

import io
import socket
from pathlib import Path

import pytest

from swarmform.config import load_config, load_config_text
from swarmform.config.models import GoalConfig
from swarmform.deploy.launch import LaunchOptions
from swarmform.deploy.preflight import check
from swarmform.deploy.status import FlightLog, StatusBoard, failure_detail, table_lines
from swarmform.runtime.clock import ManualClock
from swarmform.transport.messages import AgentState, Telemetry
from tests.builders import agent_state, swarm_toml, telemetry

ROOT = Path(__file__).resolve().parents[2]
CORRIDOR = ROOT / "configs" / "scenarios" / "corridor.toml"
CORRIDOR_MAVLINK = ROOT / "configs" / "scenarios" / "corridor_mavlink.toml"

SWARM = swarm_toml(
    "pre",
    "ab",
    shape="line",
    initial_eta=(0, 5, 5, 0, 0),
    extra="[scenario]\nduration_s = 5.0\ngoal = { beyond_y_m = 10.0 }\n"
    '[[scenario.step]]\nat_s = 0.0\ncommand = "activate"\n',
)


def swarm(vehicle: str = "sim://") -> str:
    """SWARM with agent a on `vehicle`."""
    return SWARM.replace('id = "a"', f'id = "a"\nvehicle = "{vehicle}"')


def errors(options: LaunchOptions, text: str | None = None, terminal: bool = True) -> list[str]:
    config = load_config(CORRIDOR) if text is None else load_config_text(text)
    return check(config, options, terminal).errors


def test_a_misspelt_netem_is_named_with_a_suggestion() -> None:
    assert errors(LaunchOptions(netem="los 20%")) == [
        "--netem: unknown netem option 'los' in 'los 20%' (did you mean `loss`?)"
    ]
    assert errors(LaunchOptions(netem="loss 20% delay 100ms")) == []


@pytest.mark.parametrize(
    ("vehicle", "words"),
    [
        ("sim://?start=sky", "start='sky'"),
        ("ftp:host:1", "unknown vehicle URL 'ftp:host:1'"),
        ("udpout:127.0.0.1", "must look like udpout:HOST:PORT"),
    ],
)
def test_bad_vehicle_urls_are_named_by_agent(vehicle: str, words: str) -> None:
    (problem,) = errors(LaunchOptions(), swarm(vehicle))
    assert problem.startswith("swarm.agents[a].vehicle: ") and words in problem
    # --simvehicles replaces every URL: nothing to check then.
    assert errors(LaunchOptions(simvehicles="px4"), swarm(vehicle)) == []


def test_script_ports_paths_and_terminal(tmp_path: Path) -> None:
    script = tmp_path / "s.toml"
    script.write_text('[[step]]\nat_s = 0\ncommand = "lnd"\n')
    (problem,) = errors(LaunchOptions(script=script))
    assert problem.startswith(f"--script: {script}:3: step[0].command: `lnd`")
    no_scenario = swarm().split("[scenario]")[0]
    script.write_text('[[step]]\nat_s = 0\ncommand = "land"\n')
    assert errors(LaunchOptions(script=script), no_scenario) == [
        "--script: give --duration S (the config has no [scenario] duration_s)"
    ]
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert errors(LaunchOptions(router_port=port)) == [
            f"--router-port: 127.0.0.1:{port} is already in use"
        ]
        assert errors(LaunchOptions(foxglove=True, foxglove_port=port)) == [
            f"--foxglove-port: 127.0.0.1:{port} is already in use"
        ]
        assert errors(LaunchOptions(foxglove_port=port)) == []  # no --foxglove: not used
    assert errors(LaunchOptions(router="127.0.0.1:7447")) == [
        "--router: '127.0.0.1:7447' must look like tcp/127.0.0.1:7447"
    ]
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert errors(LaunchOptions(out_dir=blocker)) == [
        f"--out: {blocker} exists and is not a directory"
    ]
    assert errors(LaunchOptions(interactive=True), terminal=False) == [
        "--interactive: the console needs a terminal (stdin and stdout a TTY)"
    ]


def test_warns_when_drones_wait_for_a_takeoff_no_step_commands() -> None:
    def warnings(config_text: str | None, **options: object) -> list[str]:
        config = load_config(CORRIDOR) if config_text is None else load_config_text(config_text)
        return check(config, LaunchOptions(**options), True).warnings  # type: ignore[arg-type]

    (warning,) = warnings(None, simvehicles="ardupilot")
    assert "wait for `takeoff`, but no step of the script commands it" in warning
    assert len(warnings(swarm("sim://?start=ground"))) == 1
    assert len(warnings(swarm("udpout:127.0.0.1:14550"))) == 1
    assert warnings(swarm()) == []  # sim:// starts in the air
    assert warnings(CORRIDOR_MAVLINK.read_text(), simvehicles="px4") == []
    assert warnings(swarm("sim://?start=ground"), interactive=True) == []  # you press t


def _state(agent: str, y_m: float) -> AgentState:
    return agent_state(agent, eta=(0.0, 5.0, 5.0, 0.0, y_m), position_m=(0.0, y_m))


def _telemetry(agent: str, mode: str, airborne: bool) -> Telemetry:
    altitude_m = 1.3 if airborne else 0.0
    return telemetry(
        agent, mode=mode, armed=airborne, airborne=airborne, tick=1, altitude_m=altitude_m
    )


def board(terminal: bool) -> tuple[StatusBoard, io.StringIO, ManualClock]:
    stream = io.StringIO()
    config = load_config_text(swarm())
    clock = ManualClock()
    b = StatusBoard(config, None, quiet=False, stream=stream, terminal=terminal, clock=clock)
    return b, stream, clock


def test_terminal_table_is_redrawn_in_place_and_notes_go_above_it() -> None:
    b, stream, _clock = board(terminal=True)
    b.status.on_state(_state("a", 12.0), 0.0)
    b.status.on_telemetry(_telemetry("a", "active", True), 0.0)
    b.render(1.0, 5.0, final=True)
    first = stream.getvalue()
    assert "goal 1/2 (y > 10 m)" in first and "t   1.0 s / 5 s" in first
    b.note("swarmform launch: b exited with code 2")  # clears the table, then the note
    b.render(2.0, 5.0, final=True)
    b.render(3.0, 5.0, final=True)  # over the previous table
    text = stream.getvalue()
    lines_drawn = len(table_lines(b.snapshot(), "pre", GoalConfig(beyond_y_m=10.0), 3.0, 5.0))
    assert text.count(f"\x1b[{lines_drawn}F\x1b[J") == 2
    assert text.index("b exited with code 2") < text.index("t   2.0 s / 5 s")
    assert text.count("swarm pre") == 3


def test_plain_output_prints_changes_once() -> None:
    b, stream, clock = board(terminal=False)
    for t_s in (1.0, 4.0, 4.6):
        clock.advance(t_s - clock.now_s())
        b.status.on_telemetry(_telemetry("a", "idle" if t_s < 4 else "active", False), t_s)
        b.render(t_s, 5.0, final=True)
    text = stream.getvalue()
    assert "\x1b" not in text
    assert text.count("a -> idle") == 1 and text.count("a -> active") == 1
    assert text.count("warning: b: never seen") == 1  # not before the start-up grace, then once


def test_failure_detail_says_who_is_behind_or_that_nobody_took_off() -> None:
    b, _, _clock = board(terminal=False)
    b.status.on_state(_state("a", 12.0), 0.0)
    b.status.on_state(_state("b", 7.5), 0.0)
    b.status.on_telemetry(_telemetry("a", "active", True), 0.0)
    b.snapshot()
    goal = GoalConfig(beyond_y_m=10.0)
    failed = {"passed": False, "passed_reason": "goal not reached"}
    assert failure_detail(failed, goal, b.flight, True) == (
        "1 of 2 drones beyond the goal (every drone at y > 10 m) at the end; "
        "behind: b at (0.0, 7.5) m"
    )
    assert failure_detail({"passed": True, "passed_reason": "x"}, goal, b.flight, True) is None
    grounded = FlightLog(ever_airborne={"a": False, "b": False})
    detail = failure_detail(failed, goal, grounded, takeoff_commanded=False)
    assert detail is not None and detail.startswith("no drone ever took off: nothing commanded")
