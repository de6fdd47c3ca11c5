"""Shared fixtures: loopback ports that parallel test runs cannot collide on, and the real SITL
autopilots (found as `tests/system/sitl.py` describes; tests needing one skip without it)."""

from __future__ import annotations

import socket
from collections.abc import Callable
from typing import TypeVar

import pytest

from swarmform.deploy import launch
from tests.system.sitl import ArduPilotBinary, Px4Binary, find_ardupilot, find_px4

T = TypeVar("T")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free port on 127.0.0.1 below the ephemeral range (`deploy.launch.free_ports`), so
    that no process's outgoing connection takes it before the test's listener binds it."""
    return launch.free_port(socket.SocketKind(kind))


@pytest.fixture
def tcp_port() -> Callable[[], int]:
    return free_port


@pytest.fixture
def udp_port() -> Callable[[], int]:
    return lambda: free_port(socket.SOCK_DGRAM)


def found_or_skip(found: T | None, why: str) -> T:
    """`found`, or skip the test saying `why`."""
    if found is None:
        pytest.skip(why)
    return found


@pytest.fixture
def ardupilot_sitl() -> ArduPilotBinary:
    """The ArduCopter SITL binary (`ARDUPILOT_SITL` or ../shared/sitl/arducopter), else skip."""
    why = "no ArduCopter SITL: set ARDUPILOT_SITL or provide ../shared/sitl/arducopter"
    return found_or_skip(find_ardupilot(), why)


@pytest.fixture
def px4_sitl() -> Px4Binary:
    """The PX4 SITL binary (`PX4_SITL` or ../shared/sitl/px4/bin/px4), else skip."""
    why = "no PX4 SITL: set PX4_SITL or provide ../shared/sitl/px4/bin/px4"
    return found_or_skip(find_px4(), why)
