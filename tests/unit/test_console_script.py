"""Scripts: TOML/CSV parsing, playback timing on a ManualClock, record → replay round trip,
and the OperatorSession driving the wire from a script and from a real joystick FIFO."""

from __future__ import annotations

import math
import os
import struct
import threading
from pathlib import Path

import numpy as np
import pytest

from swarmform.config.operator import OperatorConfig
from swarmform.console.commands import SlotPlanner
from swarmform.console.devices import JoystickDevice
from swarmform.console.mapping import InputMapper, load_profile
from swarmform.console.script import (
    Recorder,
    ScriptError,
    ScriptPlayer,
    load_script,
    parse_csv_script,
    parse_toml_script,
)
from swarmform.console.session import OperatorSession, run_loop, settle_loop
from swarmform.console.status import SwarmStatus
from swarmform.core import make_shape
from swarmform.runtime.clock import ManualClock
from swarmform.transport.messages import Message, ModeCommand, RateCommand
from tests.builders import telemetry

REPO = Path(__file__).resolve().parents[2]
TOML = """
[[step]]
at_s = 0
command = "activate"
[[step]]
at_s = 1
rate = {t_y = 1.0}
[[step]]
at_s = 2.5
command = "shape"
shape = "line"
[[step]]
at_s = 3
rate = {phi = 0.2, s_x = -0.5}
"""
CSV = """at_s,command,shape,phi,s_x,s_y,t_x,t_y,deadman
0,activate,,,,,,,
1,,,,,,,1.0,
2.5,shape,line,,,,,,
3,,,0.2,-0.5,,,,
"""


def test_toml_and_csv_parse_to_the_same_steps() -> None:
    a = parse_toml_script(TOML)
    b = parse_csv_script(CSV)
    assert a == b
    assert [s.at_s for s in a] == [0, 1, 2.5, 3]
    assert a[1].rate is not None and a[1].rate.tolist() == [0, 0, 0, 0, 1.0]
    assert a[2].command == "shape" and a[2].shape == "line" and a[2].rate is None


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[[step]]\nat_s = 1\n", "a command, a rate, or both"),
        (
            '[[step]]\nat_s = 1\ncommand = "fly"\n',
            r"s\.toml:3: step\[0\]\.command: `fly` is not one of activate",
        ),
        ('[[step]]\nat_s = -1\ncommand = "land"\n', r"step\[0\]\.at_s: must be greater"),
        ('[[step]]\nat_s = 1\ncommand = "shape"\n', "goes with shape = NAME"),
        ("[[step]]\nat_s = 1\nrate = {zoom = 1}\n", r"step\[0\]\.rate\.zoom: unknown key"),
    ],
)
def test_toml_errors(text: str, match: str) -> None:
    with pytest.raises(ScriptError, match=match):
        parse_toml_script(text, "s.toml")


def test_csv_errors_name_the_line() -> None:
    with pytest.raises(ScriptError, match=r"s\.csv:3"):
        parse_csv_script("at_s,command\n0,land\nabc,land\n", "s.csv")
    with pytest.raises(ScriptError, match="unknown CSV columns"):
        parse_csv_script("at_s,speed\n0,1\n", "s.csv")


def test_shipped_scripts_load() -> None:
    for p in (REPO / "operator" / "scripts").iterdir():
        assert load_script(p), p


def test_playback_timing_with_manual_clock() -> None:
    clock = ManualClock(100.0)
    player = ScriptPlayer(parse_toml_script(TOML), start_s=clock.now_s())
    assert [s.command for s in player.advance(clock.now_s())] == ["activate"]
    clock.advance(0.99)
    assert player.advance(clock.now_s()) == []
    assert player.rate.tolist() == [0] * 5
    clock.advance(0.01)
    assert len(player.advance(clock.now_s())) == 1
    assert player.rate[4] == 1.0
    clock.advance(1.0)
    assert player.advance(clock.now_s()) == [] and player.rate[4] == 1.0  # held
    clock.advance(1.0)  # 3.0: two steps become due at once, in order
    due = player.advance(clock.now_s())
    assert [(s.command, s.rate is not None) for s in due] == [("shape", False), (None, True)]
    np.testing.assert_allclose(player.rate, [0.2, -0.5, 0, 0, 0])
    assert player.finished


def _session(publish: list[Message], **kw: object) -> OperatorSession:
    return OperatorSession(
        OperatorConfig(),
        publish.append,
        SwarmStatus(["a1"]),
        5000,
        **kw,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("suffix", [".toml", ".csv"])
def test_record_then_replay_reproduces_the_wire(tmp_path: Path, suffix: str) -> None:
    clock = ManualClock(0.0)
    sent1: list[Message] = []
    rec = Recorder(clock.now_s())
    s1 = _session(sent1, script=ScriptPlayer(parse_toml_script(TOML), 0.0), recorder=rec)
    stop = threading.Event()
    run_loop(s1, clock, stop, end_s=4.0)
    path = tmp_path / f"rec{suffix}"
    rec.dump(path)

    clock2 = ManualClock(50.0)
    sent2: list[Message] = []
    s2 = _session(sent2, script=ScriptPlayer(load_script(path), 50.0))
    run_loop(s2, clock2, stop, end_s=54.0)

    def wire(msgs: list[Message], t0: float) -> list[tuple[object, ...]]:
        out: list[tuple[object, ...]] = []
        for m in msgs:
            if isinstance(m, RateCommand):
                out.append(("rate", round(m.sent_time_s - t0, 6), m.eta_rate, m.deadman))
            elif isinstance(m, ModeCommand):
                out.append(("mode", round(m.sent_time_s - t0, 6), m.command, m.shape))
        return out

    assert sum(isinstance(m, RateCommand) for m in sent1) == 4 * 20
    assert {m.seq for m in sent1 if isinstance(m, ModeCommand)} == {5000, 5001}  # + retries
    assert wire(sent1, 0.0) == wire(sent2, 50.0)


def test_session_publishes_at_rate_with_sequence_numbers() -> None:
    clock = ManualClock(0.0)
    sent: list[Message] = []
    s = _session(sent, script=ScriptPlayer(parse_toml_script(TOML), 0.0))
    run_loop(s, clock, threading.Event(), end_s=2.0)
    rates = [m for m in sent if isinstance(m, RateCommand)]
    modes = [m for m in sent if isinstance(m, ModeCommand)]
    assert len(rates) == 40
    assert [r.seq for r in rates] == list(range(5000, 5040))
    assert np.allclose(np.diff([r.sent_time_s for r in rates]), 0.05)
    assert rates[19].eta_rate[4] == 0.0 and rates[20].eta_rate[4] == 1.0
    # activate at t=0, retried after mode_retry_s = 1 s because a1 never acked
    assert [(m.seq, m.command, m.sent_time_s) for m in modes] == [
        (5000, "activate", 0.0),
        (5000, "activate", pytest.approx(1.0)),
    ]


def test_session_joystick_fifo_loss_gives_zero_rate_and_warning(tmp_path: Path) -> None:
    path = tmp_path / "js0"
    os.mkfifo(path)
    dev = JoystickDevice(str(path), retry_s=1.0)
    mapper = InputMapper(load_profile(REPO / "operator" / "joystick" / "default.toml"))
    sent: list[Message] = []
    s = _session(sent, device=dev, mapper=mapper)
    s.tick(0.0)
    wfd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
    os.write(wfd, struct.pack("<IhBB", 0, 1, 0x01, 6) + struct.pack("<IhBB", 0, -32767, 0x02, 3))
    s.tick(0.05)
    last = sent[-1]
    assert isinstance(last, RateCommand) and last.deadman and last.eta_rate[4] == pytest.approx(1.0)
    os.unlink(path)
    os.close(wfd)
    s.tick(0.10)
    last = sent[-1]
    assert isinstance(last, RateCommand) and not last.deadman and last.eta_rate == (0.0,) * 5
    snap = s.status.snapshot(0.1)
    assert any("writer closed" in w for w in snap.warnings)
    assert not snap.operator.device_connected
    os.mkfifo(path)
    s.tick(1.2)  # reconnects; a fresh open sees the stick at rest until new events
    assert dev.connected
    last = sent[-1]
    assert isinstance(last, RateCommand) and last.eta_rate == (0.0,) * 5
    assert not any("writer closed" in w for w in s.status.snapshot(1.2).warnings)
    dev.close()


LAND_LAST = """
[[step]]
at_s = 1.9
command = "land"
"""


@pytest.mark.parametrize("acks_at_s", [None, 4.2, 7.0])
def test_a_last_command_is_retried_after_the_duration_until_acknowledged(
    acks_at_s: float | None,
) -> None:
    """`--duration` ends 0.1 s after a scripted land: the console keeps retrying it (zero
    rate, deadman off) until the live agent acknowledges it, at most `mode_give_up_s`."""
    clock = ManualClock(0.0)
    sent: list[Message] = []
    s = _session(sent, script=ScriptPlayer(parse_toml_script(LAND_LAST), 0.0))
    s.status.on_liveliness("a1", True, 0.0)
    stop = threading.Event()
    run_loop(s, clock, stop, end_s=2.0)
    (land,) = {m.seq: m for m in sent if isinstance(m, ModeCommand)}.values()
    ack_s = math.inf if acks_at_s is None else acks_at_s
    acked = telemetry("a1", seq=2, mode_seqs_acked=(land.seq,))
    after: list[Message] = []

    def settle(now_s: float) -> bool:
        if now_s >= ack_s:
            s.status.on_telemetry(acked, now_s)
        before = len(sent)
        busy = OperatorSession.settle(s, now_s)
        after.extend(sent[before:])
        return busy

    s.settle = settle  # type: ignore[method-assign]
    settle_loop(s, clock, stop)
    retries = [m for m in after if isinstance(m, ModeCommand)]
    assert retries and all(m.seq == land.seq for m in retries)
    rates = [m for m in after if isinstance(m, RateCommand)]
    assert rates and all(not m.deadman and not any(m.eta_rate) for m in rates)
    give_up_s = s.config.mode_give_up_s  # 10 s after the land was issued at 1.9 s
    ended_s = clock.now_s()
    if acks_at_s is None or acks_at_s > 1.9 + give_up_s:
        assert ended_s == pytest.approx(2.0 + give_up_s, abs=0.06)
    else:
        assert acks_at_s <= ended_s <= acks_at_s + 0.06


class SlowPlanner(SlotPlanner):
    """A slot planner that takes `planning_s` of the console's clock (the first assignment
    used to load scipy.optimize: over a second on a loaded host)."""

    def __init__(self, clock: ManualClock, planning_s: float) -> None:
        super().__init__(4, 1.0, make_shape("grid", 4, 1.0))
        self.clock = clock
        self.planning_s = planning_s

    def assignment(self, shape: str, scale: tuple[float, float] | None = None) -> tuple[int, ...]:
        self.clock.advance(self.planning_s)
        return super().assignment(shape, scale)


def test_a_shape_command_is_stamped_when_it_is_sent_not_when_it_was_asked_for() -> None:
    """CI caught every agent applying a console's first shape command late: it was stamped
    (sent time, and effective time = sent + shape_lead_s) before its slots were planned, and
    the planning (loading the solver) took longer than the 1 s lead. With the console's clock
    the stamp is taken after the planning, so the whole lead is ahead of the agents."""
    clock = ManualClock(10.0)
    sent: list[Message] = []
    session = _session(sent, slots=SlowPlanner(clock, 1.5), clock=clock)
    msg = session.command("shape", clock.now_s(), shape="line")
    assert msg.sent_time_s == pytest.approx(11.5) == clock.now_s()
    assert msg.effective_time_s == pytest.approx(11.5 + OperatorConfig().shape_lead_s)
    assert sent[-1] is msg
    # without the clock, the time the command was asked for (the previous behaviour)
    unclocked = _session([], slots=SlowPlanner(clock, 1.5))
    asked_s = clock.now_s()
    assert unclocked.command("shape", asked_s, shape="line").sent_time_s == asked_s
