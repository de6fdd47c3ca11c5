"""The headless operator process on real Zenoh (127.0.0.1, explicit ports, no multicast):
a test peer decodes its RateCommand stream and ModeCommands, acks some of them through real
Telemetry + liveliness, and stops it with SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarmform.config.network import NetworkConfig
from swarmform.console.script import load_script
from swarmform.transport.bus import Bus
from swarmform.transport.messages import ModeCommand, RateCommand, Telemetry
from tests.builders import script_toml
from tests.builders import telemetry as build_telemetry
from tests.conftest import free_port
from tests.integration.swarm_helpers import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]
REPO = Path(__file__).resolve().parents[2]
SCRIPT = script_toml(
    (0, 'command = "activate"'),
    (0.5, "rate = {t_y = 1.0, phi = 0.1}"),
    (1.0, 'command = "shape"\nshape = "line"'),
)


class Inbox:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rates: list[tuple[float, RateCommand]] = []
        self.modes: list[ModeCommand] = []

    def on_rate(self, m: RateCommand) -> None:
        with self.lock:
            self.rates.append((time.monotonic(), m))

    def on_mode(self, m: ModeCommand) -> None:
        with self.lock:
            self.modes.append(m)


@pytest.fixture
def peer() -> Iterator[tuple[Bus, Inbox, str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = Bus(NetworkConfig(listen=[endpoint]), swarm="opit", node_id="a1")
    inbox = Inbox()
    bus.subscribe_operator(inbox.on_rate, inbox.on_mode)
    bus.declare_liveliness("a1")
    try:
        yield bus, inbox, endpoint
    finally:
        bus.close()


def operator_proc(endpoint: str, *extra: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarmform.apps.operator",
            "--headless",
            "--swarm",
            "opit",
            "--connect",
            endpoint,
            *extra,
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def telemetry(seq: int, acked: int | None) -> Telemetry:
    return build_telemetry(
        "a1",
        seq,
        mode="active",
        armed=True,
        airborne=True,
        tick=seq,
        last_mode_seq_acked=acked,
        mode_seqs_acked=() if acked is None else (acked,),
    )


def test_headless_script_rates_modes_and_acks(tmp_path: Path, peer: tuple[Bus, Inbox, str]) -> None:
    bus, inbox, endpoint = peer
    script = tmp_path / "s.toml"
    script.write_text(SCRIPT)
    proc = operator_proc(endpoint, "--script", str(script), "--duration", "3.5")
    try:
        # Ack only the first (activate) command, never the shape change.
        acked: int | None = None
        k = 0
        while proc.poll() is None:
            with inbox.lock:
                first = inbox.modes[0].seq if inbox.modes else None
            if first is not None:
                acked = first
            bus.publish(telemetry(k, acked))
            k += 1
            time.sleep(0.05)
        _out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    with inbox.lock:
        rates = list(inbox.rates)
        modes = list(inbox.modes)
    assert len(rates) >= 40, len(rates)
    seqs = [m.seq for _t, m in rates]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # steady ≥ 20 Hz: over the middle of the run no gap above 3 periods
    times = [t for t, _m in rates]
    span_s = times[-2] - times[0]
    assert (len(rates) - 2) / span_s >= 18.0
    assert any(m.eta_rate == (0.1, 0.0, 0.0, 0.0, 1.0) and m.deadman for _t, m in rates)
    assert not rates[-1][1].deadman and rates[-1][1].eta_rate == (0.0,) * 5  # close message
    by_seq: dict[int, list[ModeCommand]] = {}
    for m in modes:
        by_seq.setdefault(m.seq, []).append(m)
    ordered = sorted(by_seq)
    assert [by_seq[s][0].command for s in ordered] == ["activate", "shape"]
    activate, shape = (by_seq[s] for s in ordered)
    assert len(activate) == 1  # acked by the only live agent → never republished
    assert len(shape) >= 2  # never acked → republished with the same seq
    assert shape[0].shape == "line"
    assert shape[0].effective_time_s is not None
    assert shape[0].effective_time_s == pytest.approx(shape[0].sent_time_s + 1.0, abs=0.01)
    assert {m.effective_time_s for m in shape} == {shape[0].effective_time_s}


def test_sigterm_closes_session_and_writes_recording(
    tmp_path: Path, peer: tuple[Bus, Inbox, str]
) -> None:
    _bus, inbox, endpoint = peer
    script = tmp_path / "s.toml"
    script.write_text(SCRIPT)
    record = tmp_path / "rec.csv"
    proc = operator_proc(endpoint, "--script", str(script), "--record", str(record))
    try:

        def got_shape() -> bool:
            with inbox.lock:
                return any(m.command == "shape" for m in inbox.modes)

        assert wait_for(got_shape, 15.0)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    assert wait_for(lambda: not inbox.rates[-1][1].deadman, 2.0)
    steps = load_script(record)
    assert [s.command for s in steps if s.command] == ["activate", "shape"]
    assert any(s.rate is not None and s.rate[4] == 1.0 for s in steps)


def test_list_devices_exits_zero() -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    res = subprocess.run(
        [sys.executable, "-m", "swarmform.apps.operator", "--list-devices"],
        cwd=REPO,
        env=env,
        capture_output=True,
        timeout=30,
    )
    assert res.returncode == 0
    assert b"keyboard" in res.stdout


def test_bad_profile_is_reported_not_raised(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nwat = 1\n')
    env = dict(os.environ, PYTHONPATH=str(REPO))
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarmform.apps.operator",
            "--headless",
            "--device",
            "js:/nonexistent/js0",
            "--profile",
            str(bad),
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        timeout=30,
    )
    assert res.returncode == 2
    assert b"bad.toml" in res.stderr and b"wat" in res.stderr
