"""The status TUI driven by textual's pilot, fed by real Zenoh messages from test publishers;
plus a 16-agent responsiveness check on the same App fed in-process."""

from __future__ import annotations

import asyncio
import math
import os
import threading
import time
from pathlib import Path

import pytest
from textual.widgets import DataTable, Static

from swarmform.config.network import NetworkConfig
from swarmform.console.devices import KeyboardDevice
from swarmform.console.status import OperatorView, SwarmStatus
from swarmform.console.tui import OperatorApp
from swarmform.runtime.clock import WallClock
from swarmform.transport.bus import Bus
from swarmform.transport.messages import AgentState, NeighbourStatus, Telemetry
from tests.builders import agent_state
from tests.builders import telemetry as build_telemetry
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def state(agent: str, seq: int, k: int) -> AgentState:
    return agent_state(
        agent,
        seq,
        sent_time_s=time.monotonic(),
        eta=(0.05 * k, 10.0 + 0.1 * k, 10.0, 0.0, 2.0 + 0.01 * seq),
        position_m=(float(k), 0.0),
    )


def telemetry(agent: str, seq: int, k: int) -> Telemetry:
    return build_telemetry(
        agent,
        seq,
        sent_time_s=time.monotonic(),
        mode="active",
        armed=True,
        airborne=True,
        tick=seq,
        missed_ticks=k,
        tick_jitter_p99_s=0.002,
        neighbours={"a9": NeighbourStatus(alive=True, age_s=1.5, stale=True)} if k == 2 else {},
        links={"x": {"sent": 100.0, "delivered": 95.0, "dropped": 5.0, "mean_delay_s": 0.012}},
        min_margin_m=1.5 - 0.5 * k,
        constraint_active=k == 1,
        last_mode_seq_acked=1000 + k,
    )


class Publisher(threading.Thread):
    """One fake agent: its own Zenoh session, liveliness token, 20 Hz state, telemetry."""

    def __init__(self, endpoint: str, agent: str, k: int) -> None:
        super().__init__(daemon=True)
        self.bus = Bus(NetworkConfig(listen=[], connect=[endpoint]), swarm="tui", node_id=agent)
        self.bus.declare_liveliness(agent)
        self.agent, self.k = agent, k
        self.halt = threading.Event()

    def run(self) -> None:
        seq = 0
        while not self.halt.is_set():
            self.bus.publish(state(self.agent, seq, self.k))
            if seq % 5 == 0:
                self.bus.publish(telemetry(self.agent, seq, self.k))
            seq += 1
            self.halt.wait(0.05)

    def stop(self) -> None:
        self.halt.set()
        self.join()
        self.bus.close()


async def until(pilot_pause: object, predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        await pilot_pause(0.05)  # type: ignore[operator]
    return bool(predicate())  # type: ignore[operator]


def test_tui_fills_from_zenoh_and_warns_when_an_agent_dies(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    clock = WallClock()
    status = SwarmStatus(["a1", "a2", "a3"])
    console_bus = Bus(NetworkConfig(listen=[endpoint]), swarm="tui", node_id="operator")
    console_bus.subscribe_states(lambda m: status.on_state(m, clock.now_s()))
    console_bus.subscribe_telemetry(lambda m: status.on_telemetry(m, clock.now_s()))
    console_bus.subscribe_liveliness(lambda a, alive: status.on_liveliness(a, alive, clock.now_s()))
    status.set_operator(
        OperatorView(
            shape="grid",
            commanded_rate=(0.0, 0.0, 0.0, 0.0, 1.0),
            deadman_held=True,
            controls={"axis:3": -1.0},
            device="js:/dev/input/js0",
            last_command="#1000 activate",
        )
    )
    pubs = [Publisher(endpoint, f"a{k + 1}", k) for k in range(3)]
    keyboard = KeyboardDevice()
    app = OperatorApp(status, clock.now_s, "tui", keyboard=keyboard)
    svg_path = Path(os.environ.get("SWARMFORM_TUI_SVG", tmp_path / "operator.svg"))

    async def drive() -> None:
        async with app.run_test(size=(150, 32)) as pilot:
            for p in pubs:
                p.start()
            table = app.query_one("#agents", DataTable)

            def filled() -> bool:
                snap = app.last_snapshot
                return (
                    table.row_count == 3
                    and snap is not None
                    and all(r.alive and r.telemetry_age_s is not None for r in snap.rows)
                )

            assert await until(pilot.pause, filled, 10.0), app.last_snapshot
            assert str(table.get_cell("a2", "cons")) == "ACTIVE"
            assert table.get_cell("a1", "ack") == "#1000"
            assert table.get_cell("a1", "loss") == "5.0"
            warnings = app.query_one("#warnings", Static)
            assert "a3: stale neighbour a9" in str(warnings.render())
            assert "agent lost" not in str(warnings.render())
            app.save_screenshot(svg_path.name, str(svg_path.parent))

            pubs[2].stop()  # a3's session closes: its liveliness token disappears

            def lost() -> bool:
                return "a3: agent lost (liveliness token gone)" in str(warnings.render())

            assert await until(pilot.pause, lost, 10.0)
            assert str(table.get_cell("a3", "alive")) == "LOST"
            assert table.row_count == 3  # rows updated in place, not rebuilt

            await pilot.press("space", "w")
            keys = [e.control for e in keyboard.poll(clock.now_s())]
            assert keys == ["key:space", "key:w"]

    try:
        asyncio.run(drive())
    finally:
        for p in pubs[:2]:
            p.stop()
        console_bus.close()
    assert svg_path.exists() and "a2" in svg_path.read_text()


def test_tui_stays_responsive_with_16_agents() -> None:
    """16 agents updated at 50 Hz each from a thread; refreshes keep coming at ~5 Hz and
    each refresh (snapshot + in-place cell updates) stays far below the 200 ms budget."""
    status = SwarmStatus([f"a{k:02d}" for k in range(16)])
    clock = WallClock()
    halt = threading.Event()

    def feed() -> None:
        seq = 0
        while not halt.is_set():
            now = clock.now_s()
            for k in range(16):
                agent = f"a{k:02d}"
                status.on_liveliness(agent, True, now)
                status.on_state(state(agent, seq, k), now)
                status.on_telemetry(telemetry(agent, seq, k % 3), now)
            seq += 1
            halt.wait(0.02)

    app = OperatorApp(status, clock.now_s, "big")
    durations: list[float] = []

    async def drive() -> None:
        async with app.run_test(size=(150, 40)) as pilot:
            app.refresh_durations_s.clear()
            start = app.refresh_count
            t0 = time.monotonic()
            await pilot.pause(2.0)
            elapsed = time.monotonic() - t0
            assert app.query_one("#agents", DataTable).row_count == 16
            assert (app.refresh_count - start) / elapsed >= 3.0
            durations.extend(app.refresh_durations_s)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        asyncio.run(drive())
    finally:
        halt.set()
        feeder.join()
    assert durations
    assert max(durations) < 0.1, max(durations)
    assert not math.isnan(sum(durations))
