"""Input backends fed with real kernel js_event bytes through FIFOs and files."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from swarmform.console.devices import (
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    EvdevDevice,
    JoystickDevice,
    KeyboardDevice,
    MissingExtraError,
    NullDevice,
    SdlDevice,
    list_devices,
    open_device,
    pack_js_event,
    parse_js_events,
)


def js(value: int, type_: int, number: int, time_ms: int = 1234) -> bytes:
    """Kernel struct js_event, built independently of the code under test."""
    return struct.pack("<IhBB", time_ms, value, type_, number)


class Fifo:
    """A FIFO whose writer the test controls (the reader must open first, non-blocking)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        os.mkfifo(path)
        self.wfd: int | None = None

    def open_writer(self) -> None:
        self.wfd = os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)

    def write(self, data: bytes) -> None:
        assert self.wfd is not None
        os.write(self.wfd, data)

    def close_writer(self) -> None:
        if self.wfd is not None:
            os.close(self.wfd)
            self.wfd = None


def test_pack_matches_kernel_layout() -> None:
    assert pack_js_event(1234, -32767, JS_EVENT_AXIS, 3) == js(-32767, JS_EVENT_AXIS, 3)
    assert len(js(0, 1, 0)) == 8


def test_parse_axes_buttons_init_and_partial_tail() -> None:
    data = (
        js(32767, JS_EVENT_AXIS, 0)
        + js(-32768, JS_EVENT_AXIS, 1)
        + js(1, JS_EVENT_BUTTON | JS_EVENT_INIT, 4)
        + js(16384, JS_EVENT_AXIS, 2)[:5]
    )
    events, tail = parse_js_events(data, 7.0)
    assert [(e.kind, e.control, e.initial) for e in events] == [
        ("axis", "axis:0", False),
        ("axis", "axis:1", False),
        ("button", "button:4", True),
    ]
    assert events[0].value == 1.0
    assert events[1].value == -1.0  # -32768 clipped, not -1.00003
    assert events[2].value == 1.0
    assert all(e.time_s == 7.0 for e in events)
    assert len(tail) == 5
    events2, tail2 = parse_js_events(tail + js(16384, JS_EVENT_AXIS, 2)[5:], 8.0)
    assert tail2 == b""
    assert events2[0].control == "axis:2"
    assert events2[0].value == pytest.approx(16384 / 32767)


def test_fifo_events_loss_and_reconnect(tmp_path: Path) -> None:
    path = tmp_path / "js0"
    fifo = Fifo(path)
    dev = JoystickDevice(str(path), retry_s=1.0)
    assert dev.poll(0.0) == []  # opens the read end; no writer yet is not a loss
    assert dev.connected
    fifo.open_writer()
    fifo.write(js(1, JS_EVENT_BUTTON | JS_EVENT_INIT, 6) + js(-32767, JS_EVENT_AXIS, 3))
    events = dev.poll(0.1)
    assert [(e.control, e.value, e.initial) for e in events] == [
        ("button:6", 1.0, True),
        ("axis:3", -1.0, False),
    ]
    # A record split across two writes arrives whole.
    rec = js(32767, JS_EVENT_AXIS, 0)
    fifo.write(rec[:3])
    assert dev.poll(0.2) == []
    fifo.write(rec[3:])
    assert [e.control for e in dev.poll(0.3)] == ["axis:0"]

    # Unplug: the FIFO disappears and its writer closes.
    os.unlink(path)
    fifo.close_writer()
    assert dev.poll(0.4) == []
    assert not dev.connected
    assert dev.warning is not None and "writer closed" in dev.warning
    # Still gone at the retry time: stays disconnected, says it cannot open.
    assert dev.poll(1.5) == []
    assert not dev.connected
    assert dev.warning is not None and "cannot open" in dev.warning
    # Back: recreated; no retry before retry_s elapsed since the last attempt.
    fifo2 = Fifo(path)
    dev.poll(2.0)
    assert not dev.connected
    dev.poll(2.6)
    assert dev.connected and dev.warning is None
    fifo2.open_writer()
    fifo2.write(js(0, JS_EVENT_BUTTON, 6))
    assert [(e.control, e.value) for e in dev.poll(2.7)] == [("button:6", 0.0)]
    fifo2.close_writer()
    dev.close()


def test_regular_file_trace_is_read_and_eof_is_not_a_loss(tmp_path: Path) -> None:
    path = tmp_path / "trace.js"
    path.write_bytes(b"".join(js(v, JS_EVENT_AXIS, 1) for v in (0, 1000, 32767)))
    dev = JoystickDevice(str(path))
    events = dev.poll(0.0)
    assert [e.value for e in events] == pytest.approx([0.0, 1000 / 32767, 1.0])
    assert dev.poll(0.1) == [] and dev.connected
    dev.close()


def test_missing_path_retries_on_the_injected_clock(tmp_path: Path) -> None:
    dev = JoystickDevice(str(tmp_path / "nope"), retry_s=1.0)
    assert dev.poll(10.0) == [] and not dev.connected
    (tmp_path / "nope").write_bytes(js(1, JS_EVENT_BUTTON, 0))
    assert dev.poll(10.9) == [] and not dev.connected  # not yet due
    assert [e.control for e in dev.poll(11.0)] == ["button:0"]
    assert dev.connected


def test_keyboard_press_hold_and_release() -> None:
    kb = KeyboardDevice(hold_s=0.6)
    kb.press("w")
    ev = kb.poll(1.0)
    assert [(e.control, e.value, e.initial) for e in ev] == [("key:w", 1.0, False)]
    kb.press("w")  # auto-repeat: held, but not a new edge
    ev = kb.poll(1.3)
    assert [(e.control, e.initial) for e in ev] == [("key:w", True)]
    assert kb.poll(1.8) == []  # 1.3 + 0.6 not reached
    assert [(e.control, e.value) for e in kb.poll(1.9)] == [("key:w", 0.0)]


def test_optional_backends_name_the_extra() -> None:
    try:
        import evdev  # noqa: F401
    except ImportError:
        with pytest.raises(MissingExtraError, match=r"swarmform\[evdev\]"):
            EvdevDevice("/dev/input/event0")
    try:
        import pygame  # noqa: F401
    except ImportError:
        with pytest.raises(MissingExtraError, match=r"swarmform\[sdl\]"):
            SdlDevice(0)


def test_open_device_specs(tmp_path: Path) -> None:
    assert isinstance(open_device("none"), NullDevice)
    assert isinstance(open_device("keyboard"), KeyboardDevice)
    assert isinstance(open_device(f"js:{tmp_path}/js0"), JoystickDevice)
    assert isinstance(open_device(f"{tmp_path}/js1"), JoystickDevice)


def test_list_devices_finds_js_and_event_nodes(tmp_path: Path) -> None:
    (tmp_path / "js0").write_bytes(b"")
    (tmp_path / "event3").write_bytes(b"")
    (tmp_path / "mouse0").write_bytes(b"")

    def no_pygame(name: str) -> object:
        raise ImportError(name)

    found = [d.spec for d in list_devices(str(tmp_path), import_module=no_pygame)]
    assert found == [f"js:{tmp_path}/js0", f"evdev:{tmp_path}/event3", "sdl", "keyboard"]
