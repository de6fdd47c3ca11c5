"""Four real SITL drones per autopilot flying the shipped config through `swarmform launch`.

Real processes throughout: four autopilots (homes 10 m apart east, as the start scripts put
them), a Zenoh router on 127.0.0.1, a monitor, four agents and the headless operator playing the
config's script: take off, translate, rotate, shrink, land. Only the vehicle URLs and system ids
of the shipped config are replaced (the instances are picked free). Asserted: the launch passes,
no collision, no entry into ε, every reference slower than v_max, the manoeuvre happened, and
every vehicle ends disarmed on the ground. The ArduPilot drones start away from their slots
(`JOIN_HOMES_M`): formation flight begins with a planned join, asserted on top (every agent
planned one, the speed, ε and collision checks cover it, every drone is in its slot when the
manoeuvre starts, `JOIN_DELAY_S` later than in the shipped script); the PX4 drones start in
their slots. ArduPilot boots at `--speedup 5` and flies at SIM_SPEEDUP 1 (agents run on the
wall clock); once the scripted landing has begun and the run is recorded, the rest of the
descent is sped up (nothing is measured any more).
"""

from __future__ import annotations

import csv
import json
import os
import re
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarmform.config import load_config
from swarmform.core import vrb_position
from tests.conftest import free_port
from tests.integration.swarm_helpers import launch, metrics, processes_mentioning
from tests.system.sitl import ROOT, Fleet, fleet, processes_in, wait_until

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
RUN_S = 31.0
"""Seconds of the shipped 42 s script played here: 4 s past the land command at 27 s (the
autopilots finish the landing on their own)."""
MANOEUVRE_AT_S = 10.0
"""When the shipped script's first rate command starts the manoeuvre."""
JOIN_HOMES_M = [(2.0, -3.0), (8.0, -3.0), (22.0, -3.0), (28.0, -3.0)]
"""ArduPilot's homes (east, north): 3.6 m from the slots (0, 10, 20, 30 m east), each off in its
own direction, so the join is not a translation of η: after take-off every drone flies into
its slot through the planner (`runtime.node`'s planned join)."""
JOIN_DELAY_S = 8.0
"""The join starts when the take-off climb ends (~10 s after launch) and takes ~4 s: with homes
away from the slots the script's manoeuvre and landing start this much later (2 s of margin
for agents that start slowly on a loaded machine)."""


def sitl_config(
    tmp_path: Path, shipped: str, flying: Fleet, homes_m: list[tuple[float, float]] | None
) -> Path:
    """The shipped config with this fleet's vehicle URLs and system ids, its own name and, when
    the homes are not the shipped ones, each vehicle's origin_offset_m = its home and the
    manoeuvre `JOIN_DELAY_S` later (the join happens after the take-off climb)."""
    text = (ROOT / "configs" / shipped).read_text(encoding="utf-8")
    urls = iter(inst.agent_url for inst in flying.instances)
    sysids = iter(inst.sysid for inst in flying.instances)
    text = re.sub(r'^vehicle = "[^"]*"', lambda _m: f'vehicle = "{next(urls)}"', text, flags=re.M)
    text = re.sub(
        r"^target_system = \d+", lambda _m: f"target_system = {next(sysids)}", text, flags=re.M
    )
    if homes_m is not None:
        homes = iter(homes_m)
        text = re.sub(
            r"^origin_offset_m = \[[^]]*\]",
            lambda _m: "origin_offset_m = [{:g}, {:g}]".format(*next(homes)),
            text,
            flags=re.M,
        )
        assert next(homes, None) is None, "one origin_offset_m per agent"
        text = re.sub(
            r"^at_s = ([0-9.]+)",
            lambda m: f"at_s = {float(m[1]) + JOIN_DELAY_S * (float(m[1]) >= MANOEUVRE_AT_S):g}",
            text,
            flags=re.M,
        )
    text = re.sub(r'^name = "[^"]*"', f'name = "sitl{free_port()}"', text, count=1, flags=re.M)
    path = tmp_path / shipped
    path.write_text(text, encoding="utf-8")
    return path


class AgentCpu:
    """Samples the CPU time of the agent processes of one launch while it runs."""

    def __init__(self, marker: str) -> None:
        self.marker = marker
        self.cpu_s: dict[int, float] = {}
        self.first_s: dict[int, float] = {}
        self.last_s: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        tick = 1.0 / float(os.sysconf("SC_CLK_TCK"))
        while not self._stop.wait(0.5):
            for pid in processes_mentioning(self.marker):
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                if b"agent" not in cmd:
                    continue
                now_s = time.monotonic()
                self.cpu_s[pid] = (int(stat[11]) + int(stat[12])) * tick
                self.first_s.setdefault(pid, now_s)
                self.last_s[pid] = now_s

    def __enter__(self) -> AgentCpu:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def percent(self) -> list[float]:
        return [
            100.0 * self.cpu_s[p] / max(self.last_s[p] - self.first_s[p], 1e-9)
            for p in self.cpu_s
            if self.last_s[p] - self.first_s[p] > 5.0
        ]


def max_reference_speed_m_s(trace_csv: Path, window_s: float = 1.0) -> float:
    """Largest |Δ reference| / Δt over `window_s` windows, any agent (the monitor's trace is
    resampled by zero-order hold, so single steps would overstate short jitters). Only
    references an agent sent: when it sends none (waiting for activate, landing, an autopilot
    takeover) it publishes its estimate as its reference, which is where the drone is, not a
    setpoint."""
    rows: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    with trace_csv.open() as handle:
        for row in csv.DictReader(handle):
            ref = (float(row["ref_x_m"]), float(row["ref_y_m"]))
            if row["est_x_m"] and ref == (float(row["est_x_m"]), float(row["est_y_m"])):
                continue
            rows[row["id"]].append((float(row["t_s"]), *ref))
    fastest = 0.0
    for samples in rows.values():
        if len(samples) < 2:
            continue
        data = np.asarray(sorted(samples))
        later = np.searchsorted(data[:, 0], data[:, 0] + window_s)
        ok = later < len(data)
        a, b = data[ok], data[later[ok]]
        speed = np.hypot(b[:, 1] - a[:, 1], b[:, 2] - a[:, 2]) / (b[:, 0] - a[:, 0])
        fastest = max(fastest, float(speed.max(initial=0.0)))
    return fastest


def moving_tracking_m(trace_csv: Path, min_speed_m_s: float = 0.3) -> dict[str, float]:
    """|reference − estimate| while the reference moves faster than `min_speed_m_s` (the node
    sends its velocity as a feed-forward): median and 95th percentile over agents and frames."""
    rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
    with trace_csv.open() as handle:
        for row in csv.DictReader(handle):
            rows[row["id"]].append(
                tuple(float(row[k]) for k in ("t_s", "ref_x_m", "ref_y_m", "est_x_m", "est_y_m"))
            )
    errors: list[float] = []
    for samples in rows.values():
        if len(samples) < 2:
            continue
        data = np.asarray(sorted(samples))
        dt = np.diff(data[:, 0])
        speed = np.hypot(np.diff(data[:, 1]), np.diff(data[:, 2])) / np.maximum(dt, 1e-9)
        moving = data[1:][speed > min_speed_m_s]
        errors += list(np.hypot(moving[:, 1] - moving[:, 3], moving[:, 2] - moving[:, 4]))
    if not errors:
        return {}
    return {"median": float(np.median(errors)), "p95": float(np.percentile(errors, 95))}


def join_check(out: Path, config_path: Path, before_s: float) -> dict[str, Any]:
    """The planned join, from the agents' logs and the monitor's trace: each agent planned one;
    how far each drone was from its slot once airborne (the slot under the η it shared then)
    and at `before_s` (the manoeuvre's start)."""
    config = load_config(config_path)
    base_m = config.base_configuration()
    ids = [a.id for a in config.swarm.agents]
    rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
    with (out / "trace.csv").open() as handle:
        for row in csv.DictReader(handle):
            if row["est_x_m"] and row["est_x_m"] != "nan":
                eta = [float(row[k]) for k in ("phi", "s_x", "s_y", "t_x", "t_y")]
                rows[row["id"]].append(
                    (float(row["t_s"]), *eta, float(row["est_x_m"]), float(row["est_y_m"]))
                )
    start_m, end_m = [], []
    for k, agent_id in enumerate(ids):
        data = np.asarray(sorted(rows[agent_id]))
        slots = np.array([vrb_position(r[1:6], base_m[k]) for r in data])
        away = np.hypot(*(data[:, 6:8] - slots).T)
        start_m.append(float(away[np.searchsorted(data[:, 0], 2.0)]))
        end_m.append(float(away[np.searchsorted(data[:, 0], before_s)]))
    logs = [(out / "logs" / f"{i}.log").read_text(errors="replace") for i in ids]
    return {
        "planned_joins": [log.count("planned join") for log in logs],
        "refused": [log.count("join refused") for log in logs],
        "from_slot_at_start_m": start_m,
        "from_slot_before_manoeuvre_m": end_m,
    }


def fly_swarm(
    tmp_path: Path, autopilot: str, shipped: str, homes_m: list[tuple[float, float]] | None = None
) -> None:
    """`homes_m`: the vehicles' homes (east, north) when they are not the shipped config's slots,
    so formation flight starts with a planned join (asserted by `join_check`)."""
    boot_speedup = 5.0 if autopilot == "ardupilot" else 1.0
    delay_s = 0.0 if homes_m is None else JOIN_DELAY_S
    with fleet(autopilot, 4, boot_speedup=boot_speedup, homes_m=homes_m) as flying:
        config_path = sitl_config(tmp_path, shipped, flying, homes_m)
        out = tmp_path / "run"
        cpu0 = [inst.process.cpu_s() for inst in flying.instances]
        t0_s = time.monotonic()
        with AgentCpu(str(config_path)) as agents:
            run_s = RUN_S + delay_s
            result = launch(config_path, out, "--duration", str(run_s), timeout_s=run_s + 90.0)
        wall_s = time.monotonic() - t0_s
        sitl_cpu = [
            100.0 * (inst.process.cpu_s() - c0) / wall_s
            for inst, c0 in zip(flying.instances, cpu0, strict=True)
        ]
        if autopilot == "ardupilot":
            for watch in flying.watches:
                watch.set_param("SIM_SPEEDUP", 10.0)
        landed = [wait_until(w.disarmed_on_ground, 40.0) for w in flying.watches]
        modes = [w.modes[-3:] for w in flying.watches]
        ready_after_s = flying.ready_after_s
    assert result.returncode == 0, result.stderr[-3000:]
    assert processes_in(flying.workdir) == []  # every SITL process is gone
    m = metrics(out)
    config = load_config(config_path)
    v_max = config.controller.v_max_m_s
    fastest = max_reference_speed_m_s(out / "trace.csv")
    report = {
        "ready_after_s": ready_after_s,
        "launch_wall_s": wall_s,
        "cpu_percent_per_sitl": sitl_cpu,
        "cpu_percent_per_agent": agents.percent(),
        "max_reference_speed_m_s": fastest,
        "tracking_while_moving_m": moving_tracking_m(out / "trace.csv"),
        **{
            k: m.get(k)
            for k in (
                "passed",
                "collisions",
                "min_pair_distance_m",
                "min_pair_clearance_m",
                "min_ref_bound_margin_m",
                "max_consensus_error",
                "final_consensus_error",
                "final_eta_mean",
                "time_to_pass_s",
                "missed_ticks",
                "truth_source",
            )
        },
    }
    if homes_m is not None:
        report["join"] = join_check(out, config_path, MANOEUVRE_AT_S + delay_s - 0.3)
    # whole, where a failed assertion's repr would be cut: which drone did not land, and
    # through which modes (a rare PX4 failure in CI kept no more than that)
    report["landed"] = landed
    report["last_modes"] = modes
    print(f"\n== {autopilot} 4-drone SITL flight: {json.dumps(report)}")
    assert all(landed), modes
    assert m["truth_source"] == "estimate"  # positions came back from the autopilots
    assert m["passed"] and m["collisions"] == 0, m
    assert m["min_pair_clearance_m"] >= 0.0, m  # never inside r_i + r_j + ε
    assert fastest <= v_max + 0.05, fastest
    # the manoeuvre happened: commanded 6 m north, 0.5 rad, spacing 10 → 8 m (a starved agent
    # process loses the ticks it misses, so a loaded machine flies less of it)
    phi, s_x, _s_y, t_x, t_y = m["final_eta_mean"]
    assert 3.0 < t_y <= 6.1 and 0.25 < phi <= 0.52 and 7.9 <= s_x < 9.0, m["final_eta_mean"]
    assert t_x == pytest.approx(15.0, abs=0.1)
    assert m["final_consensus_error"] < 0.05
    assert processes_mentioning(str(out)) == []
    if homes_m is not None:  # the join: planned by every agent, from away, into the slots
        join = report["join"]
        assert join["planned_joins"] == [1, 1, 1, 1] and join["refused"] == [0] * 4, join
        assert min(join["from_slot_at_start_m"]) > 2.5, join
        assert max(join["from_slot_before_manoeuvre_m"]) < 0.5, join


@pytest.mark.xdist_group("sitl")
def test_four_ardupilot_drones_fly_the_shipped_scenario(
    tmp_path: Path, ardupilot_sitl: object
) -> None:
    fly_swarm(tmp_path, "ardupilot", "swarm4-ardupilot-sitl.toml", JOIN_HOMES_M)


@pytest.mark.xdist_group("sitl")
def test_four_px4_drones_fly_the_shipped_scenario(tmp_path: Path, px4_sitl: object) -> None:
    fly_swarm(tmp_path, "px4", "swarm4-px4-sitl.toml")
