"""The launcher decides every process's network once; a child given `network_argv(net)` runs
with exactly `net`, and the status board uses `net` itself (nothing is parsed back)."""

from __future__ import annotations

import argparse
import socket

import pytest

from swarmform.apps.common import add_network_arguments, network_from_args
from swarmform.config import load_config_text
from swarmform.config.network import NetworkConfig
from swarmform.deploy.launch import (
    LISTEN_PORTS_FROM,
    LaunchNetwork,
    LaunchOptions,
    ephemeral_port_range,
    free_port,
    free_ports,
    network_argv,
)
from tests.builders import swarm_toml

SWARM = swarm_toml(
    "net",
    "abc",
    shape="line",
    initial_eta=(0, 5, 5, 0, 0),
    extra="[network]\nliveliness_lease_s = 2.0\n",
)


def as_child_sees_it(base: NetworkConfig, net: NetworkConfig) -> NetworkConfig:
    """What a child's `network_from_args(config.network, args)` makes of `network_argv(net)`."""
    parser = argparse.ArgumentParser()
    add_network_arguments(parser)
    return network_from_args(base, parser.parse_args(network_argv(net)))


@pytest.mark.parametrize(
    "options",
    [
        LaunchOptions(),
        LaunchOptions(router_port=7499),
        LaunchOptions(router="tcp/10.0.0.1:7447"),
        LaunchOptions(peer=True),
    ],
    ids=["router", "router-port", "external-router", "peer"],
)
def test_children_run_with_the_network_the_launcher_built(options: LaunchOptions) -> None:
    config = load_config_text(SWARM, "net.toml")
    network = options.network(config)
    for net in (network.observers, *network.agents.values()):
        assert as_child_sees_it(config.network, net) == net
        assert net.liveliness_lease_s == 2.0  # the rest of [network] is the config's
    assert set(network.agents) == {"a", "b", "c"}


def test_router_launch_starts_its_router_and_everyone_is_its_client() -> None:
    config = load_config_text(SWARM, "net.toml")
    network = LaunchOptions(router_port=7499).network(config)
    assert network.router_listen == "tcp/127.0.0.1:7499"
    assert network.observers.mode == "client" and network.observers.connect == [
        "tcp/127.0.0.1:7499"
    ]
    external = LaunchOptions(router="tcp/10.0.0.1:7447").network(config)
    assert external.router_listen is None
    assert {n.connect[0] for n in external.agents.values()} == {"tcp/10.0.0.1:7447"}


def test_peer_mesh_every_agent_listens_on_its_own_port_and_dials_the_others() -> None:
    config = load_config_text(SWARM, "net.toml")
    network = LaunchNetwork.peer_mesh(config.network, config.swarm.agent_ids)
    listens = [n.listen[0] for n in network.agents.values()]
    assert len(set(listens)) == 3
    for net in network.agents.values():
        assert net.mode == "peer"
        assert sorted([*net.connect, *net.listen]) == sorted(listens)
    assert sorted(network.observers.connect) == sorted(listens)


def test_free_ports_are_free() -> None:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as sock:
            sock.bind(("127.0.0.1", free_port(kind)))


def test_free_ports_are_distinct_and_below_the_ephemeral_range() -> None:
    """Outgoing connections take ephemeral ports: a listener's port must not be one."""
    low, _ = ephemeral_port_range()
    ports = free_ports(40)
    assert len(set(ports)) == 40
    assert all(LISTEN_PORTS_FROM <= p < low for p in ports)


def test_a_process_overrides_only_what_it_is_given() -> None:
    net = NetworkConfig(mode="client", connect=["tcp/127.0.0.1:7447"])
    assert net.with_overrides(None, None, []) is net
    moved = net.with_overrides("peer", None, ["tcp/127.0.0.1:7450"])
    assert (moved.mode, moved.connect, moved.listen) == (
        "peer",
        ["tcp/127.0.0.1:7447"],
        ["tcp/127.0.0.1:7450"],
    )
    assert net.with_overrides(None, ["tcp/127.0.0.1:7448"], None).connect == ["tcp/127.0.0.1:7448"]
