"""Four agents, each flying its own MAVLink simvehicle over loopback UDP, through the corridor."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import free_port
from tests.integration.swarm_helpers import launch, metrics, processes_mentioning, swarm_config

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_corridor_over_mavlink_without_collision(tmp_path: Path, autopilot: str) -> None:
    config = swarm_config(tmp_path, f"mav{autopilot}{free_port()}", "corridor_mavlink.toml")
    config.write_text(config.read_text().replace('name = "corridormav"', f'name = "{config.stem}"'))
    out = tmp_path / "run"
    result = launch(config, out, "--simvehicles", autopilot, timeout_s=180.0)
    assert result.returncode == 0, result.stderr[-3000:]
    m = metrics(out)
    assert m["truth_source"] == "estimate"  # positions came back over MAVLink
    assert m["collisions"] == 0
    assert m["passed"], m
    assert m["min_scale"] < 0.5 * m["initial_scale"][0]
    assert m["final_consensus_error"] < 0.01
    assert processes_mentioning(str(out)) == []


def test_no_formation_setpoints_before_takeoff(tmp_path: Path) -> None:
    config = swarm_config(tmp_path, f"ground{free_port()}", "corridor_mavlink.toml")
    text = config.read_text().replace('name = "corridormav"', f'name = "{config.stem}"')
    # Activate and command a rate, but never take off: nothing may move.
    text = text.replace('command = "takeoff"', 'command = "hold"').replace(
        "duration_s = 32.0", "duration_s = 8.0"
    )
    config.write_text(text)
    out = tmp_path / "run"
    result = launch(config, out, "--simvehicles", "px4", timeout_s=120.0)
    assert result.returncode == 0, result.stderr[-3000:]
    m = metrics(out)
    assert m["steps"] > 40
    assert m["max_consensus_error"] == 0.0
    assert m["final_eta_mean"] == pytest.approx([0.0, 10.0, 10.0, 0.0, 8.0])
