"""Network (Zenoh) configuration of one swarmform process, and its translation to zenoh.Config.

What belongs here: only what the transport layer needs to open a session. The swarm name is
*not* here: it is a property of the swarm (the swarm config owns it) and is passed to
``Bus`` separately, together with the node id.

Defaults are chosen for the lab setting of this project: everything on 127.0.0.1, no multicast
scouting (which would reach other machines and other test runs), explicit endpoints, and a
short lease so a frozen or killed agent disappears from liveliness within about a second.

Precedence (decision):
  * ``zenoh_config_file`` set -> that Zenoh JSON5 file is used as-is (the expert escape
    hatch; none of the fields below are applied), except ``agent_listen`` passed explicitly to
    ``zenoh_config``, because per-process listen ports can never be shared in one file.
  * otherwise the config is built from the fields below.
  * The ``ZENOH_CONFIG`` environment variable is NOT read implicitly: a stray value in a
    developer shell would silently reroute tests and agents. Apps that want it pass
    ``zenoh_config_file=os.environ.get("ZENOH_CONFIG")`` explicitly (the router's
    ``--zenoh-config`` does exactly that as its default).
"""

from __future__ import annotations

import json
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where ``swarmform router`` listens and clients connect by default."""


def _check_endpoint(endpoint: str) -> str:
    """Zenoh locators are ``<proto>/<address>``; reject obvious typos early, with a message."""
    proto, sep, address = endpoint.partition("/")
    if not sep or not proto or not address:
        raise ValueError(f"endpoint {endpoint!r} is not of the form <proto>/<address>")
    return endpoint


class NetworkConfig(BaseModel):
    """How a process joins the Zenoh network.

    ``listen`` are the endpoints a *peer* listens on (clients never listen). The default
    ``tcp/127.0.0.1:0`` (ephemeral port on loopback) matters: Zenoh's own peer default is
    ``tcp/[::]:0``, which binds every interface and advertises every interface address via
    gossip, so peers would try to reach each other over non-loopback interfaces.
    ``connect`` are endpoints dialled at start (other peers, or the router in client mode).
    ``router_listen`` is used only by ``swarmform router``.
    ``liveliness_lease_s`` is the Zenoh link lease this process *announces*: a peer that has
    not heard from it (data or keep-alive) within the lease closes the link and drops its
    liveliness tokens. A killed process is usually detected at once (TCP reset); the lease
    bounds detection of a frozen process (SIGSTOP, hung host).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = Field(default_factory=list)
    router_listen: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER_ENDPOINT])
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    zenoh_config_file: str | None = None
    liveliness_lease_s: float = Field(default=1.0, ge=0.2, le=60.0)
    keep_alives_per_lease: int = Field(default=4, ge=1, le=20)
    connect_timeout_s: float = Field(default=10.0, gt=0.0, le=600.0)
    connect_retry_s: float = Field(default=0.1, gt=0.0, le=10.0)
    max_message_size_bytes: int = Field(default=4 * 1024 * 1024, ge=64 * 1024)
    shared_memory: bool = False
    timestamping: bool = True

    @field_validator("listen", "connect", "router_listen")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        return [_check_endpoint(e) for e in value]


def _common(net: NetworkConfig) -> dict[str, Any]:
    """Settings shared by agents, operators, monitors and the router."""
    retry_ms = max(1, round(net.connect_retry_s * 1000.0))
    return {
        "scouting": {
            "multicast": {"enabled": net.multicast_scouting},
            "gossip": {"enabled": net.gossip_scouting},
        },
        "connect": {
            "retry": {
                "period_init_ms": retry_ms,
                "period_max_ms": max(retry_ms, 1000),
                "period_increase_factor": 2.0,
            },
        },
        "transport": {
            "link": {
                "tx": {
                    "lease": max(100, round(net.liveliness_lease_s * 1000.0)),
                    "keep_alive": net.keep_alives_per_lease,
                },
                "rx": {"max_message_size": net.max_message_size_bytes},
            },
            # SHM is off by default: all our messages are small, and a SIGKILLed process
            # would leave its segments behind in /dev/shm.
            "shared_memory": {"enabled": net.shared_memory},
        },
        # Timestamps give recorders a Zenoh (HLC) time for each sample.
        "timestamping": {"enabled": net.timestamping},
    }


def _to_config(doc: dict[str, Any]) -> zenoh.Config:
    # JSON is valid JSON5, so json.dumps avoids any hand-written quoting.
    return zenoh.Config.from_json5(json.dumps(doc))


def zenoh_config(net: NetworkConfig, agent_listen: list[str] | None = None) -> zenoh.Config:
    """Build the zenoh.Config of an agent/operator/monitor process.

    ``agent_listen`` overrides ``net.listen`` (the launcher gives each agent its own port).
    In client mode nothing is listened on; ``connect`` must name the router. In client mode the
    session open fails (zenoh.ZError) if no router answers within ``connect_timeout_s``; in peer
    mode connect endpoints that are not up yet are retried in the background.
    """
    listen = [_check_endpoint(e) for e in (agent_listen if agent_listen is not None else [])]
    if net.zenoh_config_file is not None:
        cfg = zenoh.Config.from_file(net.zenoh_config_file)
        if agent_listen is not None:
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
        return cfg
    if agent_listen is None:
        listen = list(net.listen)
    doc = _common(net)
    doc["mode"] = net.mode
    doc["listen"] = {"endpoints": listen if net.mode == "peer" else []}
    doc["connect"]["endpoints"] = list(net.connect)
    if net.mode == "client":
        doc["connect"]["timeout_ms"] = max(1, round(net.connect_timeout_s * 1000.0))
    return _to_config(doc)


def router_config(net: NetworkConfig, listen: list[str] | None = None) -> zenoh.Config:
    """Build the zenoh.Config of ``swarmform router`` (mode router on ``router_listen``).

    ``listen`` overrides ``net.router_listen``; ``net.connect`` lets routers chain. A router
    that cannot bind its listen endpoint fails to open (Zenoh's router default).
    """
    endpoints = [_check_endpoint(e) for e in (listen if listen else net.router_listen)]
    if net.zenoh_config_file is not None:
        cfg = zenoh.Config.from_file(net.zenoh_config_file)
        cfg.insert_json5("mode", json.dumps("router"))
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(endpoints))
        return cfg
    doc = _common(net)
    doc["mode"] = "router"
    doc["listen"] = {"endpoints": endpoints}
    doc["connect"]["endpoints"] = list(net.connect)
    return _to_config(doc)
