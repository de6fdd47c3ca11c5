"""A recording's operator streams become a script, timed from the flight's start."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmform.config import load_config
from swarmform.experiment.whatif import whatif_config
from swarmform.recording.mcap_io import Recorder
from swarmform.recording.script import flight_from_recording
from swarmform.transport import keys
from swarmform.transport.codec import encode
from swarmform.transport.messages import AgentState, ModeCommand, RateCommand
from tests.builders import agent_state

ROOT = Path(__file__).resolve().parents[2]
CORRIDOR = ROOT / "configs/scenarios/corridor.toml"
OFFSET_S = 500.0
UNIX0_S = 1.7e9


def state(agent_id: str, seq: int, t_y: float) -> AgentState:
    return agent_state(agent_id, seq, eta=(0.0, 9.0, 8.0, 0.0, t_y), position_m=(0.0, t_y))


def test_operator_streams_become_a_compact_script(tmp_path: Path) -> None:
    config = load_config(CORRIDOR)
    path = tmp_path / "r.mcap"
    now_s = [UNIX0_S]
    recorder = Recorder(path, lambda: round(now_s[0] * 1e9), OFFSET_S, scene_config=None)

    def at(t_s: float, key: str, payload: bytes) -> None:
        now_s[0] = UNIX0_S + t_s
        recorder.on_sample(key, payload, None)

    rate_key, mode_key = keys.rate_key("corridor4"), keys.mode_key("corridor4")
    # The operator starts before the last agent has spoken (t₀ = 1.0 s).
    at(
        0.2,
        mode_key,
        encode(
            ModeCommand(
                sender_id="operator",
                seq=1,
                sent_time_s=9.0,
                command="activate",
                effective_time_s=9.3,
            )
        ),
    )
    for k, agent_id in enumerate(config.swarm.agent_ids):
        at(0.25 * (k + 1), keys.state_key("corridor4", agent_id), encode(state(agent_id, 1, 2.0)))
    for k in range(40):  # 20 Hz for 2 s: t_y' = 0 until 1.5 s, then 1 m/s
        rate = (0.0, 0.0, 0.0, 0.0, 1.0 if k >= 30 else 0.0)
        msg = RateCommand(
            sender_id="operator", seq=k + 1, sent_time_s=9.0, eta_rate=rate, deadman=True
        )
        at(0.05 * k, rate_key, encode(msg))
    land = ModeCommand(sender_id="operator", seq=2, sent_time_s=12.0, command="land")
    at(3.0, mode_key, encode(land))
    at(3.5, mode_key, encode(land))  # the console's retry: same seq, the same command
    for k, agent_id in enumerate(config.swarm.agent_ids):
        at(4.0 + 0.01 * k, keys.state_key("corridor4", agent_id), encode(state(agent_id, 2, 4.0)))
    recorder.close()

    flight = flight_from_recording(path, config)
    assert flight.initial_eta == pytest.approx((0.0, 9.0, 8.0, 0.0, 2.0))
    assert flight.duration_s == pytest.approx(4.03 - 1.0)
    timeline = [(s.at_s, s.command, None if s.rate is None else s.rate[4]) for s in flight.steps]
    assert [(round(t, 6), c, r) for t, c, r in timeline] == [
        (0.0, None, 0.0),  # rates before t₀ play at 0, in order
        (0.0, "activate", None),  # 0.2 s + 0.3 s effective delay, still before t₀
        (0.5, None, 1.0),  # 1.5 s − t₀; the 29 unchanged rates before it are not steps
        (2.0, "land", None),
    ]
    flown = whatif_config(config, flight)
    assert flown.swarm.initial_eta == pytest.approx((0.0, 9.0, 8.0, 0.0, 2.0))
    assert flown.scenario is not None and len(flown.scenario.step) == 4
    assert flown.scenario.duration_s == pytest.approx(3.03)
    assert flown.scenario.goal == config.scenario.goal  # type: ignore[union-attr]
