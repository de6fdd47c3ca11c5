"""Replay plays a recording on the replayer's clock: the messages' own times move with it."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmform.recording.mcap_io import Recorder, recording_span_s
from swarmform.recording.replay import schedule
from swarmform.transport import keys
from swarmform.transport.codec import Rejection, encode
from swarmform.transport.messages import AgentState, ModeCommand
from tests.builders import agent_state

OFFSET_S = 1000.0
"""monotonic − unix at the fake recording's start."""
UNIX0_S = 1.7e9


def state(seq: int, sent_s: float) -> AgentState:
    return agent_state(
        "uav1",
        seq,
        sent_time_s=sent_s,
        eta=(0.0, 10.0, 10.0, 0.0, 0.1 * seq),
        position_m=(0.0, 0.1 * seq),
        tick_time_s=sent_s - 0.002,
    )


def fake_recording(path: Path) -> None:
    """20 states at 10 Hz, each logged 5 ms after it was sent, and one mode command."""
    clock_ns = [0]
    recorder = Recorder(path, lambda: clock_ns[0], OFFSET_S)
    for k in range(20):
        sent_mono_s = UNIX0_S + OFFSET_S + 0.1 * k
        clock_ns[0] = round((sent_mono_s + 0.005 - OFFSET_S) * 1e9)
        recorder.on_sample(keys.state_key("s", "uav1"), encode(state(k + 1, sent_mono_s)), None)
    mode = ModeCommand(
        sender_id="operator",
        seq=1,
        sent_time_s=UNIX0_S + OFFSET_S + 2.0,
        command="land",
        effective_time_s=UNIX0_S + OFFSET_S + 2.5,
    )
    clock_ns[0] = round((UNIX0_S + 2.01) * 1e9)
    recorder.on_sample(keys.mode_key("s"), encode(mode), None)
    recorder.close()


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_times_inside_the_messages_are_rebased_onto_the_replay_clock(
    tmp_path: Path, speed: float
) -> None:
    path = tmp_path / "r.mcap"
    fake_recording(path)
    assert recording_span_s(path) == pytest.approx(2.005, abs=1e-6)
    start_s = 50.0  # the replayer's monotonic clock now: nothing like the recording's times
    items = list(schedule(path, start_s, speed))
    assert len(items) == 21
    assert items[0].due_s == start_s
    assert items[-1].position_s == pytest.approx(2.005, abs=1e-6)
    for item in items[:-1]:
        msg = item.message
        assert isinstance(msg, AgentState)
        # Sent 5 ms before it was logged, in recording time: 5 ms / speed in replay time.
        assert item.due_s - msg.sent_time_s == pytest.approx(0.005 / speed, abs=1e-6)
        assert msg.sent_time_s - msg.tick_time_s == pytest.approx(0.002 / speed, abs=1e-6)  # type: ignore[operator]
    due = [i.due_s for i in items]
    assert due == sorted(due)
    assert due[-1] - due[0] == pytest.approx(2.005 / speed, abs=1e-6)
    mode = items[-1].message
    assert isinstance(mode, ModeCommand) and not isinstance(mode, Rejection)
    assert mode.effective_time_s - mode.sent_time_s == pytest.approx(0.5 / speed, abs=1e-6)  # type: ignore[operator]


def test_a_bad_speed_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    fake_recording(path)
    with pytest.raises(ValueError, match="speed"):
        list(schedule(path, 0.0, 0.0))
