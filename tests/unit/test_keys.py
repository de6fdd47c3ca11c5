"""Key expressions: building, parsing, validation, and swarm isolation (checked with Zenoh's own
key-expression algebra, no network)."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from swarmform.transport import keys
from swarmform.transport.keys import KeyKind, ParsedKey

NAMES = st.text(
    alphabet="abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-",
    min_size=1,
    max_size=keys.MAX_NAME_LEN,
)


def test_concrete_keys_have_the_documented_layout() -> None:
    assert keys.state_key("s1", "a0") == "swarmform/s1/agent/a0/state"
    assert keys.telemetry_key("s1", "a0") == "swarmform/s1/agent/a0/telemetry"
    assert keys.rate_key("s1") == "swarmform/s1/operator/rate"
    assert keys.mode_key("s1") == "swarmform/s1/operator/mode"
    assert keys.alive_key("s1", "a0") == "swarmform/s1/alive/a0"
    assert keys.swarm_space_key("s1") == "swarmform/s1/**"


@pytest.mark.parametrize(
    "bad",
    ["", "a/b", "a*", "**", "$*", "a$b", "a#", "a?b", "a b", "é", "x" * 65, "a.b"],
)
def test_invalid_names_are_refused_everywhere(bad: str) -> None:
    assert not keys.is_valid_name(bad)
    with pytest.raises(ValueError, match="invalid"):
        keys.state_key(bad, "a0")
    with pytest.raises(ValueError, match="invalid"):
        keys.state_key("s1", bad)
    with pytest.raises(ValueError, match="invalid"):
        keys.swarm_space_key(bad)
    with pytest.raises(ValueError, match="invalid"):
        keys.alive_key("s1", bad)


def test_valid_names_are_accepted() -> None:
    for name in ["a", "A-b_9", "x" * 64, "-", "_"]:
        assert keys.validate_name(name) == name


@given(swarm=NAMES, agent=NAMES)
def test_parse_inverts_build(swarm: str, agent: str) -> None:
    assert keys.parse_key(keys.state_key(swarm, agent)) == ParsedKey(KeyKind.STATE, swarm, agent)
    assert keys.parse_key(keys.telemetry_key(swarm, agent)) == ParsedKey(
        KeyKind.TELEMETRY, swarm, agent
    )
    assert keys.parse_key(keys.alive_key(swarm, agent)) == ParsedKey(KeyKind.ALIVE, swarm, agent)
    assert keys.parse_key(keys.rate_key(swarm)) == ParsedKey(KeyKind.RATE, swarm, None)
    assert keys.parse_key(keys.mode_key(swarm)) == ParsedKey(KeyKind.MODE, swarm, None)


@pytest.mark.parametrize(
    "key",
    [
        "",
        "swarmform",
        "swarmform/s1",
        "other/s1/agent/a0/state",
        "swarmform/s1/agent/a0",
        "swarmform/s1/agent/a0/state/extra",
        "swarmform/s1/agent/a0/position",
        "swarmform/s1/agent/*/state",
        "swarmform/*/agent/a0/state",
        "swarmform/s1/operator/joystick",
        "swarmform/s1/operator/rate/x",
        "swarmform/s1/alive/a0/x",
        "swarmform/s1/alive/**",
        "swarmform/s$1/alive/a0",
        "swarmform/s1/unknown/a0",
    ],
)
def test_parse_rejects_foreign_keys(key: str) -> None:
    assert keys.parse_key(key) is None


@given(st.text(max_size=300))
def test_parse_never_raises(key: str) -> None:
    parsed = keys.parse_key(key)
    if parsed is not None:
        assert keys.is_valid_name(parsed.swarm)


def test_wildcards_match_exactly_their_swarm() -> None:
    """Zenoh's own intersection test: the swarm chunk isolates swarms completely."""
    ours = [
        keys.all_states_key("alpha"),
        keys.all_telemetry_key("alpha"),
        keys.all_alive_key("alpha"),
        keys.swarm_space_key("alpha"),
    ]
    theirs = [
        keys.state_key("beta", "a0"),
        keys.telemetry_key("beta", "a0"),
        keys.rate_key("beta"),
        keys.mode_key("beta"),
        keys.alive_key("beta", "a0"),
        keys.swarm_space_key("beta"),
        keys.swarm_space_key("alpha-2"),
        keys.state_key("alpha2", "a0"),
    ]
    for mine in ours:
        for other in theirs:
            assert not zenoh.KeyExpr(mine).intersects(zenoh.KeyExpr(other)), (mine, other)
    space = zenoh.KeyExpr(keys.swarm_space_key("alpha"))
    for own in [
        keys.state_key("alpha", "a0"),
        keys.telemetry_key("alpha", "a0"),
        keys.rate_key("alpha"),
        keys.mode_key("alpha"),
        keys.alive_key("alpha", "a0"),
    ]:
        assert space.includes(zenoh.KeyExpr(own))
    states = zenoh.KeyExpr(keys.all_states_key("alpha"))
    assert states.includes(zenoh.KeyExpr(keys.state_key("alpha", "a-7")))
    assert not states.intersects(zenoh.KeyExpr(keys.telemetry_key("alpha", "a0")))
    assert not states.intersects(zenoh.KeyExpr(keys.rate_key("alpha")))


@given(swarm=NAMES, agent=NAMES)
def test_every_built_key_is_a_canonical_zenoh_key(swarm: str, agent: str) -> None:
    for key in [
        keys.state_key(swarm, agent),
        keys.telemetry_key(swarm, agent),
        keys.alive_key(swarm, agent),
        keys.all_states_key(swarm),
        keys.swarm_space_key(swarm),
    ]:
        assert str(zenoh.KeyExpr(key)) == key
