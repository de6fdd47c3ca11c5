"""Configuration: every invalid case gets an error that names the file and the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmform.config import ConfigError, load_config, load_config_text
from swarmform.core.consensus import consensus_convexity_number
from tests.builders import swarm_toml

ROOT = Path(__file__).resolve().parents[2]

MINIMAL = swarm_toml("t", "abcd")


def test_minimal_config_loads_with_defaults() -> None:
    config = load_config_text(MINIMAL, "minimal.toml")
    assert config.swarm.agent_ids == ("a", "b", "c", "d")
    assert config.controller.resolved_xi == pytest.approx(2.9677, abs=1e-3)
    base = config.base_configuration()
    assert base.shape == (4, 2)
    assert abs(base.mean(axis=0)).max() < 1e-12


@pytest.mark.parametrize(
    "path",
    sorted([*(ROOT / "configs").glob("*.toml"), *(ROOT / "configs" / "scenarios").glob("*.toml")]),
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_every_shipped_swarm_config_is_valid(path: Path) -> None:
    config = load_config(path)
    n = len(config.swarm.agents)
    c = config.controller
    # Every shipped swarm runs the delay-robust (convex) consensus update.
    assert c.delay_robust_consensus
    assert consensus_convexity_number(c.dt_s, c.consensus_gain, n, c.normalise_consensus) <= 1.0


def _error(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_config_text(text, "bad.toml")
    return str(info.value)


def test_unknown_key_is_rejected_with_file_and_field() -> None:
    message = _error(MINIMAL + "\n[controller]\nrate_hzz = 10\n")
    assert "bad.toml" in message and "controller.rate_hzz" in message


def test_consensus_must_be_a_convex_combination() -> None:
    """Issue 9 item 4: the paper's λ = 4 at N = 4 gives the own copy the weight −0.2."""
    paper = "\n[controller]\nconsensus_gain = 4.0\nnormalise_consensus = false\n"
    message = _error(MINIMAL + paper)
    assert "Δt·λ·(N−1) = 1.2 must be ≤ 1" in message
    assert "any bounded delay" in message and "3.33 or less" in message
    # The ways out the message names all load: a lower gain, normalising, the old rule.
    load_config_text(MINIMAL + paper.replace("4.0", "3.3"))
    load_config_text(MINIMAL + paper.replace("false", "true"))
    load_config_text(MINIMAL + paper + "delay_robust_consensus = false\n")
    normalised = _error(MINIMAL + "\n[controller]\nconsensus_gain = 12.0\n")
    assert "Δt·λ = 1.2 must be ≤ 1" in normalised


def test_the_delay_free_rule_still_guards_the_paper_gains() -> None:
    message = _error(
        MINIMAL
        + "\n[controller]\nconsensus_gain = 6.0\nnormalise_consensus = false\n"
        + "delay_robust_consensus = false\n"
    )
    assert "Δt·λ·N" in message and "< 2" in message


def test_wmsr_needs_3f_plus_1_members() -> None:
    wmsr = '\n[controller]\nconsensus = "wmsr"\nconsensus_gain = 4.0\n'
    load_config_text(MINIMAL + wmsr + "wmsr_f = 1\n")  # 4 = 3·1 + 1
    message = _error(MINIMAL + wmsr + "wmsr_f = 2\n")
    assert "N ≥ 3F + 1 = 7" in message and "has 4" in message
    # W-MSR's weights must stay positive: Δt·λ = 1 is convex but leaves no self-weight.
    strict = _error(MINIMAL + wmsr.replace("4.0", "10.0") + "wmsr_f = 1\n")
    assert "W-MSR needs a positive self-weight" in strict


def test_dt_must_not_exceed_one_second() -> None:
    message = _error(MINIMAL + "\n[controller]\nrate_hz = 0.5\nconsensus_gain = 0.1\n")
    assert "controller" in message and "≤ 1" in message


def test_covariance_must_be_spd() -> None:
    text = MINIMAL.replace(
        '[[swarm.agents]]\nid = "a"',
        '[[swarm.agents]]\nid = "a"\ncovariance = { covariance_m2 = [[0.01, 0.02], [0.02, 0.01]] }',
    )
    message = _error(text)
    assert "bad.toml:8: swarm.agents[a].covariance: covariance_m2 must be positive" in message


def test_covariance_must_be_symmetric() -> None:
    text = MINIMAL.replace(
        '[[swarm.agents]]\nid = "a"',
        '[[swarm.agents]]\nid = "a"\ncovariance = { covariance_m2 = [[0.01, 0.0], [0.001, 0.01]] }',
    )
    assert "symmetric" in _error(text)


def test_ids_must_be_unique() -> None:
    message = _error(MINIMAL.replace('id = "b"', 'id = "a"'))
    assert "unique" in message and "'a'" in message


def test_at_least_two_agents() -> None:
    text = '[swarm]\nshape = "line"\n[[swarm.agents]]\nid = "solo"\n'
    assert "at least 2 agents" in _error(text)


def test_radius_must_be_positive() -> None:
    message = _error(MINIMAL.replace('id = "a"', 'id = "a"\nradius_m = -0.4'))
    assert message == "bad.toml:8: swarm.agents[a].radius_m: must be greater than 0 (got -0.4)"


def test_obstacle_overlapping_a_start_position() -> None:
    # Agent positions at s = 10: (±5, ±5).
    message = _error(MINIMAL + "\n[[obstacles]]\nx_m = 5.0\ny_m = 5.2\nradius_m = 0.5\n")
    assert "obstacles" in message and "overlaps" in message


def test_shared_base_coordinate_is_rejected() -> None:
    text = MINIMAL.replace('shape = "grid"', "coordinates = [[0, 0], [1, 0], [1, 0], [0, 1]]")
    assert "share a base coordinate" in _error(text)


def test_p_coll_and_xi_are_exclusive() -> None:
    assert "not both" in _error(MINIMAL + "\n[controller]\np_coll = 1e-3\nxi = 3.0\n")


def test_xi_may_be_given_directly() -> None:
    config = load_config_text(MINIMAL + "\n[controller]\nxi = 3.0\n")
    assert config.controller.resolved_xi == 3.0


def test_not_toml_names_the_file() -> None:
    assert _error("[swarm\n").startswith("bad.toml:1: not valid TOML")


def test_missing_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nothere\.toml: cannot read"):
        load_config(tmp_path / "nothere.toml")


def test_covariance_schedule_is_applied_in_order() -> None:
    text = MINIMAL.replace(
        'id = "a"',
        'id = "a"\ncovariance_schedule = '
        "[{ at_s = 5.0, sigma_m = 0.3 }, { at_s = 9.0, sigma_m = 0.2 }]",
    )
    agent = load_config_text(text).swarm.agent("a")
    assert agent.covariance_at(0.0)[0][0] == pytest.approx(0.01)
    assert agent.covariance_at(6.0)[0][0] == pytest.approx(0.09)
    assert agent.covariance_at(10.0)[0][0] == pytest.approx(0.04)


def test_unsorted_schedule_is_rejected() -> None:
    text = MINIMAL.replace(
        'id = "a"',
        'id = "a"\ncovariance_schedule = '
        "[{ at_s = 5.0, sigma_m = 0.3 }, { at_s = 1.0, sigma_m = 0.2 }]",
    )
    assert "sorted" in _error(text)


@pytest.mark.parametrize("command", ["sim", "monitor", "launch"])
def test_commands_report_a_bad_config_and_exit_2(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from swarmform.apps.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(MINIMAL + "\n[controller]\nrate_hzz = 10\n", encoding="utf-8")
    argv = [command, str(bad)] if command != "monitor" else [command, "--config", str(bad)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"swarmform {command}: {bad}:16: controller.rate_hzz: unknown key" in err


def test_unknown_keys_name_the_agent_and_line_and_suggest_the_key() -> None:
    text = MINIMAL.replace('id = "c"', 'id = "c"\nradius = 0.4')
    assert _error(text) == (
        "bad.toml:12: swarm.agents[c].radius: unknown key; did you mean `radius_m`?"
    )
    text = MINIMAL.replace('id = "b"', 'id = "b"\ncovariance = { sigmam = 0.2 }')
    assert _error(text) == (
        "bad.toml:10: swarm.agents[b].covariance.sigmam: unknown key; did you mean `sigma_m`?"
    )
    # No near name: the known keys instead.
    message = _error(MINIMAL + "\n[runtime]\nzzz = 1\n")
    assert message.startswith("bad.toml:16: runtime.zzz: unknown key (known: stale_after_s,")


def test_whole_config_rules_have_no_pydantic_prefix_and_point_at_their_table() -> None:
    message = _error(MINIMAL + "\n[controller]\nconsensus_gain = 12.0\n")
    assert message.startswith("bad.toml:15: controller: Δt·λ = 1.2 must be ≤ 1")
    assert "Value error" not in message and "top level" not in message
    message = _error(MINIMAL.replace('id = "b"', 'id = "a"'))
    assert message == "bad.toml:2: swarm: agent ids must be unique, repeated: ['a']"


def test_misspelt_choice_and_step_get_a_suggestion_and_line() -> None:
    text = MINIMAL + (
        '\n[scenario]\n[[scenario.step]]\nat_s = 0\ncommand = "takeoff"\n'
        '[[scenario.step]]\nat_s = 1\ncommand = "lnd"\n'
    )
    assert _error(text) == (
        "bad.toml:21: scenario.step[1].command: `lnd` is not one of activate, takeoff, land, "
        "hold, resume, shape, estop, next_shape, previous_shape; did you mean `land`?"
    )


def test_key_lines_follow_tables_arrays_and_multiline_values() -> None:
    from swarmform.config.loader import toml_key_lines

    text = (
        "top = 1\n"
        "[a]\n"
        "b = [\n"
        "  1,\n"
        "  c = 2,\n"  # inside the multi-line array: not a key
        "]\n"
        's = """\n'
        "x = 1\n"  # inside a multi-line string: not a key
        '"""\n'
        "[[a.items]]\n"
        "id = 'p'\n"
        "[[a.items]]\n"
        "id = 'q'\n"
        "[a.items.sub]\n"
        "k.l = 3   # dotted\n"
    )
    lines = toml_key_lines(text)
    assert lines[("top",)] == 1
    assert lines[("a", "b")] == 3
    assert ("a", "c") not in lines and ("a", "x") not in lines
    assert lines[("a", "s")] == 7
    assert lines[("a", "items", 0, "id")] == 11
    assert lines[("a", "items", 1, "id")] == 13
    assert lines[("a", "items", 1, "sub", "k", "l")] == 15


def test_state_rate_defaults_to_every_tick_up_to_10_hz_and_may_be_set() -> None:
    ten = load_config_text(MINIMAL + "[controller]\nrate_hz = 10.0\n").controller
    assert ten.state_every_tick and ten.state_period_s == pytest.approx(0.1)
    five = load_config_text(MINIMAL + "[controller]\nrate_hz = 5.0\n").controller
    assert five.state_every_tick and five.state_period_s == pytest.approx(0.2)
    twenty = load_config_text(MINIMAL + "[controller]\nrate_hz = 20.0\n").controller
    assert twenty.state_rate_hz is None
    assert not twenty.state_every_tick and twenty.state_period_s == pytest.approx(0.1)
    every = load_config_text(MINIMAL + "[controller]\nrate_hz = 20.0\nstate_rate_hz = 20.0\n")
    assert every.controller.state_every_tick
    assert every.controller.state_period_s == pytest.approx(0.05)


def test_the_default_state_rate_is_checked_like_a_given_one() -> None:
    with pytest.raises(ValueError, match=r"stale_after_s = 0\.3 s spans fewer than 4 state"):
        load_config_text(
            MINIMAL + "[controller]\nrate_hz = 20.0\n[runtime]\nstale_after_s = 0.3\n"
            "lost_after_s = 1.0\n"
        )


@pytest.mark.parametrize(
    ("tables", "match"),
    [
        ("[controller]\nrate_hz = 10.0\nstate_rate_hz = 20.0\n", r"between 2 Hz and rate_hz"),
        ("[controller]\nrate_hz = 10.0\nstate_rate_hz = 1.0\n", r"between 2 Hz and rate_hz"),
        (
            "[controller]\nrate_hz = 10.0\nstate_rate_hz = 2.0\n[runtime]\nstale_after_s = 1.5\n",
            r"stale_after_s = 1\.5 s spans fewer than 4 state periods",
        ),
        (
            "[controller]\nrate_hz = 10.0\nstate_rate_hz = 2.0\n"
            "[runtime]\nstale_after_s = 2.0\nlost_after_s = 3.0\nmax_lead_s = 0.4\n",
            r"max_lead_s = 0\.4 s is shorter than a state period",
        ),
    ],
)
def test_a_state_rate_inconsistent_with_the_tick_or_staleness_is_refused(
    tables: str, match: str
) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config_text(MINIMAL + tables, "rate.toml")
