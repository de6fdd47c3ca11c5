"""Generate docker-compose projects for an N-drone swarm: a pure function → dict → YAML.

`compose_project(agents, vehicle)` returns the Compose document; `to_yaml` renders it. The
shipped docker/compose.yml and docker/compose.sitl.yml are exactly
`swarmform compose --agents 4 --vehicle sim|sitl` (a test keeps them from drifting).

Services (all from the one swarmform image, role = command):
  * `router` — Zenoh router on tcp/0.0.0.0:7447; every other service is a Zenoh client of
    `tcp/router:7447` (no multicast scouting, which container networks do not carry anyway).
  * `agent-<id>` — one per drone. `sim`: the built-in simulated vehicle inside the agent.
    `simvehicle`: a `vehicle-<id>` service runs `swarmform simvehicle` (ArduPilot flavour)
    listening on TCP 5760+10k, the agent connects `tcp:vehicle-<id>:<port>`. `sitl`: a
    `sitl-<id>` service runs ArduCopter SITL (image from $ARDUPILOT_SITL_IMAGE, instance -Ik,
    SERIAL0 on TCP 5760+10k, homes 10 m apart east, as agents/sitl/start_ardupilot_sitl.sh).
  * `monitor` — writes metrics.json, trace.csv, network.json and figures into the
    `monitor-data` volume when stopped (`docker compose stop monitor`).
  * `operator` — the headless operator playing the embedded script once.
  * profile `netem` (`docker compose --profile netem up`): one `netem-<id>` sidecar per agent
    sharing the agent's network namespace (`network_mode: service:agent-<id>`) that applies
    the kernel's netem to its traffic: `tc qdisc replace dev eth0 root netem $SWARMFORM_NETEM`
    (default "loss random 20% delay 100ms 20ms"; the same tc-netem vocabulary as `--netem`).
    Needs NET_ADMIN, so it runs as root in its own container; the swarm services do not.

The swarm config and the operator script are embedded as Compose `configs` (`content:`),
mounted at /etc/swarmform/, so a generated file is self-contained. Healthchecks: router = TCP
accept, agents = their Zenoh liveliness token answers through the router
(`python -m swarmform.deploy.health`), monitor/operator = the router is reachable.
Restart policies: router, agents, vehicles and monitor `unless-stopped`; the operator
`on-failure` (a played script ends with exit 0 and must not restart and replay).
"""

from __future__ import annotations

from typing import Any, Literal

import yaml

from swarmform.experiment.tomlout import dumps

VehicleKind = Literal["sim", "simvehicle", "sitl"]
ROUTER_PORT = 7447
MAVLINK_BASE_PORT = 5760
CONFIG_DIR = "/etc/swarmform"
DEFAULT_NETEM = "loss random 20% delay 100ms 20ms"
HOME = (-35.363261, 149.165230, 584.0)
SPACING_M = 10.0


def agent_ids(n: int) -> list[str]:
    return [f"uav{k + 1}" for k in range(n)]


def _vehicle_host(vehicle: VehicleKind, agent_id: str) -> str:
    return f"{'vehicle' if vehicle == 'simvehicle' else 'sitl'}-{agent_id}"


def swarm_config(n: int, vehicle: VehicleKind) -> dict[str, Any]:
    """The swarm TOML mapping the agents, monitor and operator share.

    A grid at scale 10 m around the origin; for N ≥ 5 the consensus sum is normalised, since
    all-to-all consensus at λ = 4, Δt = 0.1 s is unstable for Δt·λ·N ≥ 2 (config validation).
    MAVLink vehicles: target_system k+1; SITL homes are k·10 m east, hence origin_offset_m.
    """
    agents: list[dict[str, Any]] = []
    for k, agent_id in enumerate(agent_ids(n)):
        entry: dict[str, Any] = {"id": agent_id, "radius_m": 0.4, "covariance": {"sigma_m": 0.1}}
        if vehicle == "sim":
            entry["vehicle"] = "sim://"
        else:
            port = MAVLINK_BASE_PORT + 10 * k
            entry["vehicle"] = f"tcp:{_vehicle_host(vehicle, agent_id)}:{port}"
            offset = [SPACING_M * k, 0.0] if vehicle == "sitl" else [0.0, 0.0]
            entry["mavlink"] = {
                "target_system": k + 1,
                "origin_offset_m": offset,
                "min_position_sigma_m": 0.05,
            }
        agents.append(entry)
    return {
        "swarm": {
            "name": f"swarm{n}",
            "shape": "grid",
            "initial_eta": [0.0, 10.0, 10.0, 0.0, 0.0],
            "altitude_m": 1.3 if vehicle == "sim" else 5.0,
            "agents": agents,
        },
        "controller": {
            "rate_hz": 10.0,
            "consensus_gain": 4.0,
            "normalise_consensus": n >= 5,
            "v_max_m_s": 2.0,
            "p_coll": 1.5e-3,
            "clearance_m": 3.0,
        },
    }


def operator_script(vehicle: VehicleKind) -> dict[str, Any]:
    """Activate, fly 20 m north at 1 m/s, stop; MAVLink vehicles take off first."""
    start_s = 0.0 if vehicle == "sim" else 15.0
    steps: list[dict[str, Any]] = []
    if vehicle != "sim":
        steps.append({"at_s": 0.0, "command": "takeoff"})
    steps += [
        {"at_s": start_s, "command": "activate"},
        {"at_s": start_s + 1.0, "rate": {"t_y": 1.0}},
        {"at_s": start_s + 21.0, "rate": {"t_y": 0.0}},
    ]
    return {"step": steps}


def _start_enu(n: int) -> list[tuple[float, float]]:
    import numpy as np

    from swarmform.core import make_shape, vrb_positions

    eta = np.array([0.0, 10.0, 10.0, 0.0, 0.0])
    return [(float(x), float(y)) for x, y in vrb_positions(eta, make_shape("grid", n, 1.0))]


def compose_project(
    agents: int = 4,
    vehicle: VehicleKind = "sim",
    image: str = "swarmform:latest",
    netem: str = DEFAULT_NETEM,
) -> dict[str, Any]:
    """The Compose document (a plain dict) for `agents` drones on `vehicle`s."""
    if agents < 2:
        raise ValueError(f"a formation needs at least 2 agents, got {agents}")
    config = swarm_config(agents, vehicle)
    swarm = config["swarm"]["name"]
    connect = f"tcp/router:{ROUTER_PORT}"
    cfg_path = f"{CONFIG_DIR}/swarm.toml"
    mounts = [
        {"source": "swarm", "target": cfg_path},
        {"source": "script", "target": f"{CONFIG_DIR}/script.toml"},
    ]
    net_args = ["--mode", "client", "--connect", connect]
    router_probe = ["CMD", "python", "-m", "swarmform.deploy.health", "tcp", connect]
    timing = {"interval": "5s", "timeout": "4s", "retries": 5, "start_period": "10s"}
    services: dict[str, Any] = {
        "router": {
            "image": image,
            "command": ["router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"],
            "restart": "unless-stopped",
            "healthcheck": {
                "test": [
                    "CMD",
                    "python",
                    "-m",
                    "swarmform.deploy.health",
                    "tcp",
                    f"tcp/127.0.0.1:{ROUTER_PORT}",
                ],
                **timing,
            },
        }
    }
    ids = agent_ids(agents)
    starts = _start_enu(agents)
    for k, agent_id in enumerate(ids):
        depends: dict[str, Any] = {"router": {"condition": "service_healthy"}}
        port = MAVLINK_BASE_PORT + 10 * k
        if vehicle == "simvehicle":
            host = _vehicle_host(vehicle, agent_id)
            east, north = starts[k]
            services[host] = {
                "image": image,
                "command": [
                    "simvehicle",
                    "--autopilot",
                    "ardupilot",
                    "--listen",
                    f"tcpin:0.0.0.0:{port}",
                    "--sysid",
                    str(k + 1),
                    "--start-enu",
                    f"{east:g},{north:g}",
                    "--ready-after",
                    "2",
                ],
                "restart": "unless-stopped",
            }
            depends[host] = {"condition": "service_started"}
        elif vehicle == "sitl":
            host = _vehicle_host(vehicle, agent_id)
            lat, lon, alt = HOME
            import math

            lon_k = lon + math.degrees(SPACING_M * k / (6378100.0 * math.cos(math.radians(lat))))
            services[host] = {
                "image": "${ARDUPILOT_SITL_IMAGE:?set ARDUPILOT_SITL_IMAGE (ArduCopter SITL)}",
                "working_dir": f"/sitl/copter{k}",
                "command": [
                    "arducopter",
                    f"-I{k}",
                    "--model",
                    "+",
                    "--defaults",
                    "${ARDUPILOT_DEFAULTS:-/ardupilot/copter.parm}",
                    "--home",
                    f"{lat:.6f},{lon_k:.7f},{alt:g},0",
                    "--sysid",
                    str(k + 1),
                    "--serial0",
                    "tcp:0",
                    "--speedup",
                    "1",
                ],
                "restart": "unless-stopped",
            }
            depends[host] = {"condition": "service_started"}
        services[f"agent-{agent_id}"] = {
            "image": image,
            "command": ["agent", "--config", cfg_path, "--id", agent_id, *net_args],
            "configs": mounts[:1],
            "depends_on": depends,
            "restart": "unless-stopped",
            "healthcheck": {
                "test": [
                    "CMD",
                    "python",
                    "-m",
                    "swarmform.deploy.health",
                    "alive",
                    "--connect",
                    connect,
                    "--swarm",
                    swarm,
                    "--id",
                    agent_id,
                ],
                **timing,
            },
        }
    agents_healthy = {f"agent-{i}": {"condition": "service_healthy"} for i in ids}
    services["monitor"] = {
        "image": image,
        "command": ["monitor", "--config", cfg_path, *net_args, "--out", "/data/monitor"],
        "configs": mounts[:1],
        "volumes": ["monitor-data:/data"],
        "depends_on": {"router": {"condition": "service_healthy"}},
        "restart": "unless-stopped",
        "stop_grace_period": "60s",
        "healthcheck": {"test": router_probe, **timing},
    }
    services["operator"] = {
        "image": image,
        "command": [
            "operator",
            "--config",
            cfg_path,
            "--headless",
            "--script",
            f"{CONFIG_DIR}/script.toml",
            *net_args,
        ],
        "configs": mounts,
        "depends_on": {**agents_healthy, "monitor": {"condition": "service_started"}},
        "restart": "on-failure",
        "healthcheck": {"test": router_probe, **timing},
    }
    for agent_id in ids:
        services[f"netem-{agent_id}"] = {
            "image": image,
            "profiles": ["netem"],
            "network_mode": f"service:agent-{agent_id}",
            "cap_add": ["NET_ADMIN"],
            "user": "root",
            "entrypoint": ["/bin/sh", "-c"],
            "command": [
                "tc qdisc replace dev eth0 root netem $${SWARMFORM_NETEM} && exec sleep infinity"
            ],
            "environment": {"SWARMFORM_NETEM": f"${{SWARMFORM_NETEM:-{netem}}}"},
            "depends_on": {f"agent-{agent_id}": {"condition": "service_started"}},
            "restart": "unless-stopped",
        }
    return {
        "name": f"swarmform-{swarm}-{vehicle}",
        "services": services,
        "configs": {
            "swarm": {"content": dumps(config)},
            "script": {"content": dumps(operator_script(vehicle))},
        },
        "volumes": {"monitor-data": {}},
    }


def to_yaml(document: dict[str, Any], vehicle: VehicleKind, agents: int) -> str:
    header = (
        f"# Generated by `swarmform compose --agents {agents} --vehicle {vehicle}`; do not edit\n"
        "# (tests/unit/test_compose_generate.py checks the shipped files equal the generator).\n"
        "# Build the image first: docker build -f docker/Dockerfile -t swarmform:latest .\n"
    )
    body = yaml.dump(document, Dumper=_Dumper, sort_keys=False, width=100, allow_unicode=True)
    return header + body


class _Dumper(yaml.SafeDumper):
    """No anchors/aliases (humans read these files); lists of scalars on one line."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = all(isinstance(v, str | int | float) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


def _represent_str(dumper: yaml.SafeDumper, data: str) -> yaml.Node:
    style = "|" if "\n" in data else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", data, style=style)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(str, _represent_str)
