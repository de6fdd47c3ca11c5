"""Shared fixtures: loopback ports that parallel test runs cannot collide on."""

from __future__ import annotations

import socket
from collections.abc import Callable

import pytest


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port the kernel just handed out on 127.0.0.1 (bind to 0, read it back, release)."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@pytest.fixture
def tcp_port() -> Callable[[], int]:
    return free_port


@pytest.fixture
def udp_port() -> Callable[[], int]:
    return lambda: free_port(socket.SOCK_DGRAM)
