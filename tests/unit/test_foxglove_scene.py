"""The swarm in Foxglove's well-known schemas, in a recording: present, valid, and right."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from swarmform.config import load_config
from swarmform.io.foxglove import (
    ETA_TOPIC,
    MARGINS_TOPIC,
    SCENE_TOPIC,
    WELL_KNOWN,
    layout_text,
)
from swarmform.recording.mcap_io import Recorder, iter_recording
from swarmform.transport import keys
from swarmform.transport.codec import encode
from swarmform.transport.messages import AgentState, NeighbourStatus
from tests.builders import agent_state
from tests.builders import telemetry as build_telemetry
from tests.foxglove_helpers import decode

ROOT = Path(__file__).resolve().parents[2]
CORRIDOR = ROOT / "configs/scenarios/corridor.toml"
UNIX0_NS = 1_700_000_000 * 10**9
FRAMES = 12


def state(agent_id: str, k: int, x_m: float, y_m: float) -> AgentState:
    return agent_state(
        agent_id,
        k + 1,
        sent_time_s=100.0 + 0.1 * k,
        eta=(0.1, 10.0, 10.0, 0.0, y_m),
        position_m=(x_m + 0.05, y_m),
        reference_m=(x_m, y_m + 0.2),
        true_position_m=(x_m, y_m),
    )


def record(path: Path) -> None:
    """Four drones flying north; uav1 and uav2 only 4.0 m apart (inside their ~4.2 m bound)."""
    config = load_config(CORRIDOR)
    now = [UNIX0_NS]
    recorder = Recorder(path, lambda: now[0], 50.0, {"swarm": "corridor4"}, scene_config=config)
    xs = {"uav1": -2.0, "uav2": 2.0, "uav3": -5.0, "uav4": 5.0}
    ys = {"uav1": 0.0, "uav2": 0.0, "uav3": -6.0, "uav4": -6.0}
    for k in range(FRAMES):
        for i, agent_id in enumerate(config.swarm.agent_ids):
            now[0] = UNIX0_NS + k * 100_000_000 + i * 1_000_000
            msg = state(agent_id, k, xs[agent_id], ys[agent_id] + 0.1 * k)
            recorder.on_sample(keys.state_key("corridor4", agent_id), encode(msg), None)
        telemetry = build_telemetry(
            "uav1",
            k + 1,
            sent_time_s=100.0 + 0.1 * k,
            mode="active",
            armed=True,
            airborne=True,
            tick=k,
            neighbours={"uav2": NeighbourStatus(alive=True, age_s=0.1, stale=False)},
            links={"uav2": {"delivered": 10.0, "dropped": 0.0}},
        )
        recorder.on_sample(keys.telemetry_key("corridor4", "uav1"), encode(telemetry), None)
    recorder.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "scene.mcap"
    record(path)
    return path


def messages(path: Path) -> dict[str, list[tuple[Any, Any, Any]]]:
    by_topic: dict[str, list[tuple[Any, Any, Any]]] = {}
    with path.open("rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages(log_time_order=True):
            by_topic.setdefault(channel.topic, []).append((schema, channel, message))
    return by_topic


def test_the_recording_carries_the_well_known_schemas_beside_the_json_channels(
    recording: Path,
) -> None:
    by_topic = messages(recording)
    for topic, schema_name in WELL_KNOWN.items():
        assert topic in by_topic, topic
        schema, channel, _ = by_topic[topic][0]
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            schema_name,
            "protobuf",
            "protobuf",
        )
        for schema, _, message in by_topic[topic]:
            decode(schema.name, schema.data, message.data)  # valid against its own schema
    # One scene frame per control period of message time, once every agent has spoken.
    assert len(by_topic[SCENE_TOPIC]) == FRAMES
    # The JSON channels of the key space are still there, one per key.
    assert {r.key for r in iter_recording(recording)} == {
        *(keys.state_key("corridor4", f"uav{i}") for i in range(1, 5)),
        keys.telemetry_key("corridor4", "uav1"),
    }
    for topic in (ETA_TOPIC, MARGINS_TOPIC):
        for schema, channel, message in by_topic[topic]:
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))


def test_the_scene_shows_drones_obstacles_the_tight_pair_and_links(recording: Path) -> None:
    config = load_config(CORRIDOR)
    schema, _, message = messages(recording)[SCENE_TOPIC][-1]
    scene = decode(schema.name, schema.data, message.data)
    entities = {e.id: e for e in scene.entities}
    assert len(entities["obstacles"].cylinders) == len(config.all_obstacles())
    uav1 = entities["drone/uav1"]
    true_sphere = uav1.spheres[0].pose.position
    assert (true_sphere.x, true_sphere.y) == pytest.approx((-2.0, 0.1 * (FRAMES - 1)))
    assert true_sphere.z == pytest.approx(config.swarm.altitude_m)
    assert uav1.spheres[0].size.x == pytest.approx(0.8)  # the drone's diameter
    assert uav1.spheres[1].color.a < 1.0  # the estimate, translucent
    assert (uav1.cubes[0].pose.position.x, uav1.cubes[0].pose.position.y) == pytest.approx(
        (-2.0, 0.1 * (FRAMES - 1) + 0.2)
    )  # the reference
    # uav1–uav2: 4.0 m apart against a bound of 0.8 + 3 + ξ√λ ≈ 4.2 m: broken, drawn red.
    bar = entities["bounds"].lines[0]
    ends = [(p.x, p.y) for p in bar.points[:2]]
    assert math.dist(*ends) == pytest.approx(4.22, abs=0.05)
    assert bar.colors[0].r > 0.8 and bar.colors[0].g < 0.2
    assert entities["bounds"].texts[0].text.startswith("-0.2")
    assert len(entities["links"].lines[0].points) == 2  # uav1's view of uav2
    assert len(entities["formation"].lines[0].points) == 5  # hull of 4 references, closed


def test_margins_and_eta_channels_carry_what_the_layout_plots(recording: Path) -> None:
    by_topic = messages(recording)
    margins = json.loads(by_topic[MARGINS_TOPIC][-1][2].data)
    assert margins["min_clearance_m"] == pytest.approx(4.0 - 0.8 - 3.0)
    assert margins["pairs"]["uav1-uav2"] < 0.0
    eta = json.loads(by_topic[ETA_TOPIC][-1][2].data)
    assert eta["uav1"]["phi_deg"] == pytest.approx(math.degrees(0.1))
    layout = layout_text()
    for path in ("/swarm/margins.min_clearance_m", "/swarm/eta.mean.phi_deg"):
        assert path in layout
        topic, *fields = path.split(".")
        doc = margins if topic == MARGINS_TOPIC else eta
        for name in fields:
            doc = doc[name]
        assert isinstance(doc, float)


def test_the_shipped_layout_is_the_generated_one() -> None:
    assert (ROOT / "docs/foxglove/swarmform-layout.json").read_text() == layout_text()


def test_agents_never_import_the_foxglove_sdk() -> None:
    code = "import sys, swarmform.apps.agent; print('foxglove' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
