"""The console as an operator meets it (textual pilot, no network): a legend generated from the
profile, the `?` overlay, the deadman hint, the confirmation before `activate` after a land,
the vehicle and altitude columns and the waiting-for-takeoff warning."""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest
from textual.pilot import Pilot
from textual.widgets import DataTable, Static

from swarmform.config.operator import OperatorConfig
from swarmform.console.devices import KeyboardDevice
from swarmform.console.mapping import InputMapper, Profile, load_profile
from swarmform.console.session import CONFIRM_WINDOW_S, OperatorSession
from swarmform.console.status import WAITING_FOR_TAKEOFF_AFTER_S, SwarmStatus
from swarmform.console.tui import HelpScreen, OperatorApp, row_cells
from swarmform.transport.messages import Message, ModeCommand, RateCommand, Telemetry
from tests.builders import telemetry as build_telemetry

ROOT = Path(__file__).resolve().parents[2]
KEYBOARD = ROOT / "operator" / "joystick" / "keyboard.toml"
AGENTS = ("a1", "a2")


def telemetry(agent: str, seq: int, mode: str, armed: bool, airborne: bool) -> Telemetry:
    altitude_m = 1.3 if airborne else 0.0
    return build_telemetry(
        agent, seq, mode=mode, armed=armed, airborne=airborne, tick=seq, altitude_m=altitude_m
    )


class Console:
    """An OperatorSession with a keyboard and its TUI, ticked by hand on a manual time."""

    def __init__(self, profile: Profile) -> None:
        self.status = SwarmStatus(AGENTS)
        self.sent: list[Message] = []
        self.keyboard = KeyboardDevice()
        self.now_s = 100.0
        self.session = OperatorSession(
            OperatorConfig(),
            self.sent.append,
            self.status,
            1000,
            device=self.keyboard,
            mapper=InputMapper(profile),
        )
        self.app = OperatorApp(
            self.status,
            lambda: self.now_s,
            "unit",
            keyboard=self.keyboard,
            refresh_hz=0.2,  # refreshed by hand below
            profile=profile,
        )

    def report(self, mode: str, armed: bool, airborne: bool, seq: int = 1) -> None:
        for agent in AGENTS:
            self.status.on_liveliness(agent, True, self.now_s)
            self.status.on_telemetry(telemetry(agent, seq, mode, armed, airborne), self.now_s)

    def tick(self, dt_s: float = 0.05) -> None:
        self.now_s += dt_s
        self.session.tick(self.now_s)
        self.app.refresh_view()

    def panel(self) -> str:
        return str(self.app.query_one("#swarm", Static).render())

    def commands(self) -> list[str]:
        issued = {m.seq: m.command for m in self.sent if isinstance(m, ModeCommand)}
        return [issued[seq] for seq in sorted(issued)]  # without the retries of one command

    def last_rate(self) -> RateCommand:
        rates = [m for m in self.sent if isinstance(m, RateCommand)]
        return rates[-1]


def drive(console: Console, body: Callable[[Pilot[int]], Awaitable[None]]) -> None:
    async def run() -> None:
        async with console.app.run_test(size=(160, 40)) as pilot:
            await body(pilot)

    asyncio.run(run())


OWN_PROFILE = (
    'name = "own"\ndeadman = "button:5"\n'
    '[[rate]]\ncontrol = "axis:1"\nparameter = "t_y"\n'
    '[[command]]\ncontrol = "button:2"\ncommand = "takeoff"\n'
    '[[command]]\ncontrol = "key:z"\ncommand = "land"\n'
)


@pytest.mark.parametrize(
    ("profile_text", "expected", "absent"),
    [
        (
            KEYBOARD.read_text(),
            ["SPACE deadman on/off", "w/s ṫy ±", "t takeoff", "ENTER activate", "g land", "? all"],
            ["button"],
        ),
        (
            OWN_PROFILE,
            ["button 5 deadman (hold)", "axis 1 ṫy", "button 2 takeoff", "z land"],
            ["w/s"],
        ),
    ],
    ids=["keyboard", "own"],
)
def test_legend_is_generated_from_the_active_profile(
    tmp_path: Path, profile_text: str, expected: list[str], absent: list[str]
) -> None:
    path = tmp_path / "profile.toml"
    path.write_text(profile_text)
    console = Console(load_profile(path))

    async def body(pilot: Pilot[int]) -> None:
        text = str(console.app.query_one("#legend", Static).render())
        for words in expected:
            assert words in text, (words, text)
        for words in absent:
            assert words not in text

    drive(console, body)


def test_help_overlay_lists_every_key_and_swallows_keys_while_open() -> None:
    console = Console(load_profile(KEYBOARD))

    async def body(pilot: Pilot[int]) -> None:
        await pilot.press("question_mark")
        assert isinstance(console.app.screen, HelpScreen)
        shown = console.app.screen.query_one("#help-text", Static)
        assert shown.size.width > 60 and shown.size.height > 20  # laid out, not collapsed
        text = str(shown.render())
        assert "move y (north): ṫy +/− 1 m/s" in text and "emergency stop" in text
        console.keyboard.poll(console.now_s)  # the `?` itself
        await pilot.press("w", "t")
        assert console.keyboard.poll(console.now_s) == []  # nothing flies from the help
        await pilot.press("escape")
        assert not isinstance(console.app.screen, HelpScreen)
        await pilot.press("w")
        assert [e.control for e in console.keyboard.poll(console.now_s)] == ["key:w"]

    drive(console, body)


def test_a_rate_key_with_the_deadman_released_sends_zero_and_says_press_space() -> None:
    console = Console(load_profile(KEYBOARD))
    console.report("active", armed=True, airborne=True)

    async def body(pilot: Pilot[int]) -> None:
        console.tick()
        assert "to fly" not in console.panel()  # nothing asked for: no hint
        await pilot.press("w")
        console.tick()
        assert console.last_rate().eta_rate == (0.0, 0.0, 0.0, 0.0, 0.0)
        assert "press SPACE to fly" in console.panel()
        await pilot.press("space", "w")
        console.tick()
        assert console.last_rate().eta_rate[4] == 1.0 and console.last_rate().deadman
        assert "press SPACE to fly" not in console.panel()

    drive(console, body)


def test_activate_after_land_needs_a_second_press() -> None:
    console = Console(load_profile(KEYBOARD))
    console.report("landed", armed=False, airborne=False)

    async def body(pilot: Pilot[int]) -> None:
        await pilot.press("enter")
        console.tick()
        assert console.commands() == []
        assert "activate after land? press ENTER again" in console.panel()
        # Too late: the window closes, the prompt goes, and the next press asks again.
        console.tick(CONFIRM_WINDOW_S + 0.5)
        assert "activate after land" not in console.panel()
        await pilot.press("enter")
        console.tick()
        assert console.commands() == []
        console.tick(1.0)  # the key is released (a terminal reports no releases: a timeout)
        await pilot.press("enter")
        console.tick()
        assert console.commands() == ["activate"]
        assert "activate after land" not in console.panel()
        # Airborne and idle again (after a takeoff): activate goes at once.
        console.report("idle", armed=True, airborne=True, seq=2)
        console.tick(1.0)
        await pilot.press("t")
        console.tick()
        await pilot.press("enter")
        console.tick()
        assert console.commands() == ["activate", "takeoff", "activate"]

    drive(console, body)


def test_table_shows_landed_disarmed_altitude_and_waiting_for_takeoff() -> None:
    console = Console(load_profile(KEYBOARD))
    console.report("active", armed=False, airborne=False)

    async def body(pilot: Pilot[int]) -> None:
        console.tick()
        table = console.app.query_one("#agents", DataTable)
        assert str(table.get_cell("a1", "vehicle")) == "disarmed"
        assert table.get_cell("a1", "alt") == "0.0"
        warnings = console.app.query_one("#warnings", Static)
        assert "waiting" not in str(warnings.render()) and "takeoff" not in str(warnings.render())
        console.report("active", armed=False, airborne=False, seq=2)  # still on the ground
        console.tick(WAITING_FOR_TAKEOFF_AFTER_S + 0.1)
        text = str(warnings.render())
        assert "a1: active but on the ground: no formation flight until `takeoff`" in text
        console.report("active", armed=True, airborne=True, seq=3)
        console.tick()
        assert "until `takeoff`" not in str(warnings.render())
        assert str(table.get_cell("a2", "vehicle")) == "airborne"
        assert table.get_cell("a2", "alt") == "1.3"

    drive(console, body)
    row = console.status.snapshot(console.now_s).rows[0]
    assert str(row_cells(dataclasses.replace(row, mode="landed"))["mode"]) == "landed"


def test_a_refresh_while_the_app_closes_does_nothing() -> None:
    """The app prunes its screens before its refresh timer stops: a refresh in between finds
    no table, and must not raise (run_test and a real console re-raise it on exit)."""
    console = Console(load_profile(KEYBOARD))
    console.report("active", armed=True, airborne=True)

    async def body(pilot: Pilot[int]) -> None:
        console.tick()
        before = console.app.last_snapshot
        await console.app.query_one("#agents", DataTable).remove()
        console.tick()
        assert console.app.last_snapshot is before

    drive(console, body)
