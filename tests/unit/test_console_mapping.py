"""Mapping math (dead zone, expo, inversion), the shipped profiles, deadman and command edges."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarmform.console.events import InputEvent
from swarmform.console.mapping import InputMapper, ProfileError, load_profile, shape_axis

REPO = Path(__file__).resolve().parents[2]
PROFILES = REPO / "operator" / "joystick"


def ax(n: int, v: float, initial: bool = False) -> InputEvent:
    return InputEvent(0.0, "axis", f"axis:{n}", v, initial)


def bt(n: int, v: float, initial: bool = False) -> InputEvent:
    return InputEvent(0.0, "button", f"button:{n}", v, initial)


def key(k: str, v: float = 1.0) -> InputEvent:
    return InputEvent(0.0, "key", f"key:{k}", v)


@pytest.mark.parametrize(
    ("x", "dz", "e", "want"),
    [
        (0.05, 0.1, 0.0, 0.0),
        (-0.1, 0.1, 0.0, 0.0),
        (0.55, 0.1, 0.0, 0.5),
        (-1.0, 0.1, 0.0, -1.0),
        (1.0, 0.2, 0.5, 1.0),
        (0.5, 0.0, 1.0, 0.125),
        (0.5, 0.0, 0.5, 0.5 * 0.5 + 0.5 * 0.125),
        (-0.6, 0.2, 0.5, -(0.5 * 0.5 + 0.5 * 0.125)),
        (3.0, 0.0, 0.0, 1.0),
        (float("nan"), 0.0, 0.0, 0.0),  # min/max clipping made it 1.0: full deflection
        (float("inf"), 0.1, 0.5, 0.0),
        (float("-inf"), 0.1, 0.5, 0.0),
    ],
)
def test_shape_axis(x: float, dz: float, e: float, want: float) -> None:
    assert shape_axis(x, dz, e) == pytest.approx(want)


def test_default_profile_reproduces_reference_mapping() -> None:
    m = InputMapper(load_profile(PROFILES / "default.toml"))
    out = m.apply([bt(6, 1), ax(0, 0.5), ax(1, 0.25), ax(2, -0.75), ax(3, 1.0), bt(4, 1)])
    # φ̇ = 0.2(b4 − b5), ṡx = 0.8 a0, ṡy = −0.8 a1, ṫx = a2, ṫy = −a3
    np.testing.assert_allclose(out.rate, [0.2, 0.4, -0.2, -0.75, -1.0])
    out = m.apply([bt(5, 1)])
    assert out.rate[0] == pytest.approx(0.0)
    out = m.apply([bt(4, 0)])
    assert out.rate[0] == pytest.approx(-0.2)


def test_deadman_zeroes_rates_until_held() -> None:
    m = InputMapper(load_profile(PROFILES / "default.toml"))
    out = m.apply([ax(3, -1.0)])
    assert not out.deadman_held
    np.testing.assert_array_equal(out.rate, np.zeros(5))
    assert out.raw_rate[4] == pytest.approx(1.0)  # shown, not sent
    assert m.apply([bt(6, 1)]).rate[4] == pytest.approx(1.0)
    assert m.apply([bt(6, 0)]).rate[4] == 0.0


def test_deadman_not_required_ignores_profile_deadman() -> None:
    m = InputMapper(load_profile(PROFILES / "default.toml"), deadman_required=False)
    assert m.apply([ax(2, 0.5)]).rate[3] == pytest.approx(0.5)


def test_profile_without_deadman_rejected_when_required(tmp_path: Path) -> None:
    p = tmp_path / "nodm.toml"
    p.write_text('name = "x"\n[[rate]]\ncontrol = "axis:0"\nparameter = "t_x"\n')
    with pytest.raises(ProfileError, match="no deadman"):
        InputMapper(load_profile(p))
    assert InputMapper(load_profile(p), deadman_required=False).apply([ax(0, 1)]).rate[3] == 1.0


def test_xbox_trigger_deadman_and_dead_zone() -> None:
    m = InputMapper(load_profile(PROFILES / "xbox.toml"))
    out = m.apply([ax(2, -1.0, initial=True), ax(4, -1.0)])
    assert not out.deadman_held  # trigger at rest
    out = m.apply([ax(2, 0.9)])
    assert out.deadman_held
    assert out.rate[4] == pytest.approx(1.0)  # −axis4 at full deflection
    assert m.apply([ax(3, 0.05)]).rate[3] == 0.0  # inside the dead zone


def test_xbox_hat_fires_next_and_previous_shape() -> None:
    m = InputMapper(load_profile(PROFILES / "xbox.toml"))
    assert m.apply([ax(6, 1.0)]).commands == ("next_shape",)
    assert m.apply([ax(6, 1.0)]).commands == ()  # held, no repeat
    assert m.apply([ax(6, 0.0)]).commands == ()
    assert m.apply([ax(6, -1.0)]).commands == ("previous_shape",)


def test_commands_fire_on_press_edge_not_on_initial_state() -> None:
    m = InputMapper(load_profile(PROFILES / "default.toml"))
    assert m.apply([bt(3, 1, initial=True)]).commands == ()  # already down at open
    assert m.apply([bt(3, 0)]).commands == ()
    assert m.apply([bt(3, 1)]).commands == ("takeoff",)
    assert m.apply([bt(8, 1), bt(1, 1)]).commands == ("estop", "land")


def test_reset_on_device_loss_zeroes_everything() -> None:
    m = InputMapper(load_profile(PROFILES / "default.toml"))
    m.apply([bt(6, 1), ax(2, 1.0)])
    m.reset()
    out = m.output()
    assert not out.deadman_held
    np.testing.assert_array_equal(out.raw_rate, np.zeros(5))


def test_keyboard_latch_and_keys() -> None:
    m = InputMapper(load_profile(PROFILES / "keyboard.toml"))
    assert m.apply([key("w")]).rate[4] == 0.0
    out = m.apply([key("space")])
    assert out.deadman_held and out.rate[4] == pytest.approx(1.0)
    m.apply([key("space", 0.0)])
    assert m.apply([key("w", 0.0), key("a")]).rate[3] == pytest.approx(-1.0)
    assert not m.apply([key("space")]).deadman_held  # second press toggles off
    assert m.apply([key("n")]).commands == ("next_shape",)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ('name="x"\nbogus = 1\n', "bogus"),
        (
            'name="x"\n[[rate]]\ncontrol="axis:0"\nparameter="zoom"\n',
            "bad.toml:4: rate[0].parameter: `zoom` is not one of phi",
        ),
        ('name="x"\n[[rate]]\ncontrol="stick0"\nparameter="phi"\n', "rate[0].control"),
        (
            'name="x"\n[[rate]]\ncontrol="axis:0"\nparameter="phi"\ndead_zone=1.0\n',
            "bad.toml:5: rate[0].dead_zone",
        ),
        (
            'name="x"\n[[command]]\ncontrol="button:1"\ncommand="fly"\n',
            "command[0].command: `fly` is not one of",
        ),
        ('name="x"\ndeadman="button:x"\n', "deadman"),
    ],
)
def test_profile_errors_name_file_and_field(tmp_path: Path, body: str, field: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(ProfileError) as info:
        load_profile(p)
    assert str(p) in str(info.value)
    assert field in str(info.value)


def test_profile_invalid_toml_names_file(tmp_path: Path) -> None:
    p = tmp_path / "broken.toml"
    p.write_text("name = ")
    with pytest.raises(ProfileError, match=r"broken\.toml"):
        load_profile(p)
