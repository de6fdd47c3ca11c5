"""SwarmStatus aggregation, warnings, and concurrent ingestion; TUI cell formatting."""

from __future__ import annotations

import math
import threading

import pytest

from swarmform.console.status import OperatorView, SwarmStatus, link_loss_and_latency
from swarmform.console.tui import row_cells, swarm_text
from swarmform.transport.messages import AgentState, NeighbourStatus, Telemetry
from tests.builders import agent_state
from tests.builders import telemetry as build_telemetry


def state(agent: str, seq: int, eta: tuple[float, float, float, float, float]) -> AgentState:
    return agent_state(agent, seq, eta=eta)


def telemetry(agent: str, **kw: object) -> Telemetry:
    base: dict[str, object] = dict(
        mode="active", armed=True, airborne=True, tick=100, missed_ticks=2, tick_jitter_p99_s=0.001
    )
    return build_telemetry(agent, **{**base, **kw})


def test_consensus_distance_wraps_angles() -> None:
    st = SwarmStatus(["a1", "a2"])
    st.on_liveliness("a1", True, 0.0)
    st.on_liveliness("a2", True, 0.0)
    st.on_state(state("a1", 1, (math.pi - 0.1, 10, 10, 0, 0)), 0.0)
    st.on_state(state("a2", 1, (-math.pi + 0.1, 10, 10, 0, 2)), 0.0)
    snap = st.snapshot(0.1)
    assert snap.consensus_eta is not None
    assert abs(abs(snap.consensus_eta[0]) - math.pi) < 1e-9  # circular mean, not 0
    assert snap.consensus_eta[4] == pytest.approx(1.0)
    d = {r.agent_id: r.consensus_distance for r in snap.rows}
    assert d["a1"] == pytest.approx(math.hypot(0.1, 1.0))
    assert d["a2"] == pytest.approx(math.hypot(0.1, 1.0))


def test_out_of_order_state_ignored() -> None:
    st = SwarmStatus()
    st.on_state(state("a1", 5, (0, 10, 10, 1, 0)), 0.0)
    st.on_state(state("a1", 4, (0, 10, 10, 9, 0)), 0.1)
    row = st.snapshot(0.1).rows[0]
    assert row.eta is not None and row.eta[3] == 1


def test_link_counters_to_loss_and_latency() -> None:
    links = {
        "a2": {"sent": 100, "delivered": 90, "dropped": 10, "mean_delay_s": 0.010},
        "a3": {"sent": 100, "delivered": 100, "dropped": 0, "mean_delay_s": 0.020},
    }
    loss, lat = link_loss_and_latency(links)
    assert loss == pytest.approx(5.0)
    assert lat == pytest.approx(1000 * (90 * 0.01 + 100 * 0.02) / 190)
    assert link_loss_and_latency({}) == (None, None)


def test_warnings_and_row_fields() -> None:
    st = SwarmStatus(["a1", "a2", "a3", "a4"])
    for a in ("a1", "a2", "a3"):
        st.on_liveliness(a, True, 0.0)
        st.on_state(state(a, 1, (0, 10, 10, 0, 0)), 0.0)
    st.on_telemetry(
        telemetry(
            "a1",
            min_margin_m=0.3,
            constraint_active=True,
            infeasible=True,
            last_mode_seq_acked=42,
            operator_failsafe=True,
            neighbours={"a2": NeighbourStatus(alive=True, age_s=2.0, stale=True)},
            links={"a2": {"sent": 10, "dropped": 1, "delivered": 9, "mean_delay_s": 0.005}},
            warnings=("vehicle degraded",),
            late_commands=1,
        ),
        0.0,
    )
    st.on_liveliness("a3", False, 0.5)
    snap = st.snapshot(2.0)
    w = "\n".join(snap.warnings)
    assert "a1: stale neighbour a2" in w
    assert "a1: operator failsafe" in w
    assert "a1: constraints infeasible" in w
    assert "a1: vehicle degraded" in w
    assert "a1: 1 timed command(s) arrived late, applied on receipt" in w
    assert "a3: agent lost (liveliness token gone)" in w
    assert "a4: never seen" in w
    assert "a2: state stale (2.0 s)" in w
    assert "a3: state stale" not in w  # lost already says it
    r1 = snap.rows[0]
    assert (r1.agent_id, r1.mode_seq_acked, r1.missed_ticks, r1.loss_pct) == ("a1", 42, 2, 10.0)
    assert st.live_agents() == ["a1", "a2"]
    assert st.acks() == {"a1": 42, "a2": None, "a3": None, "a4": None}
    cells = row_cells(r1)
    assert str(cells["cons"]) == "INFEAS" and cells["ack"] == "#42" and cells["loss"] == "10.0"
    # Lost agents do not pull the consensus mean.
    assert snap.consensus_eta is None  # all states stale at t=2


def test_operator_view_and_extra_warnings_in_snapshot() -> None:
    st = SwarmStatus()
    st.set_operator(
        OperatorView(
            shape="line",
            commanded_rate=(0, 0, 0, 0, 1.0),
            deadman_held=True,
            controls={"axis:3": -1.0},
            device="js:/dev/input/js0",
            device_connected=False,
            device_warning="unplugged",
        ),
        ["mode #7 land not acked by a2"],
    )
    snap = st.snapshot(0.0)
    assert snap.warnings == ("input: unplugged", "mode #7 land not acked by a2")
    text = swarm_text(snap, "alpha")
    assert "shape line" in text and "DISCONNECTED" in text and "ṫy=+1.00" in text
    assert "axis:3=-1.00" in text


def test_concurrent_ingestion_is_consistent() -> None:
    """Four 'Zenoh threads' write while another thread snapshots; nothing is lost or torn."""
    st = SwarmStatus()
    n_agents, n_msgs = 16, 300
    stop = threading.Event()
    snaps: list[int] = []

    def writer(k: int) -> None:
        for agent in range(k, n_agents, 4):
            for seq in range(n_msgs):
                st.on_state(state(f"a{agent}", seq, (0, 10, 10, float(seq), 0)), 0.0)
                st.on_telemetry(telemetry(f"a{agent}", seq=seq), 0.0)

    def reader() -> None:
        while not stop.is_set():
            snaps.append(len(st.snapshot(0.0).rows))

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    r = threading.Thread(target=reader)
    r.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    r.join()
    snap = st.snapshot(0.0)
    assert len(snap.rows) == n_agents
    assert all(row.eta is not None and row.eta[3] == n_msgs - 1 for row in snap.rows)
    assert snaps == sorted(snaps)  # rows only ever appear


def test_a_lost_agent_heads_the_warnings_however_many_follow() -> None:
    """The console shows the first lines of the list: a drone lost comes before every
    survivor's echo of it, although its row is the last one."""
    agents = ["a1", "a2", "a3", "a4"]
    st = SwarmStatus(agents)
    for k, agent in enumerate(agents):
        st.on_liveliness(agent, True, 0.0)
        st.on_state(state(agent, 1, (0.0, 10, 10, float(k), 0)), 0.0)
    lost = {"a4": NeighbourStatus(alive=False, age_s=2.0, stale=True)}
    for agent in agents[:3]:
        st.on_telemetry(telemetry(agent, neighbours=lost), 0.0)
    st.on_liveliness("a4", False, 0.05)
    warnings = st.snapshot(0.1).warnings
    assert warnings[0] == "a4: agent lost (liveliness token gone)"
    assert [w for w in warnings[1:] if "stale neighbour a4" in w] == [
        f"{a}: stale neighbour a4" for a in agents[:3]
    ]
