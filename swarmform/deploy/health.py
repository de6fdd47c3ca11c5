"""Container health probes, run by compose healthchecks: `python -m swarmform.deploy.health`.

    health tcp tcp/127.0.0.1:7447                     # something accepts there
    health alive --connect tcp/router:7447 --swarm S --id uav1   # agent's liveliness token
    health session --connect tcp/router:7447          # the router admits this service
    health listening 5760                             # a TCP port in LISTEN (a simvehicle)
    health listening tcp/0.0.0.0:7447                 # ... given as an endpoint (the router)

On a secured swarm `alive` and `session` speak as the service's own identity: `--security
mtls|usrpwd --key-dir /run/secrets --identity agent.uav1` (the files `swarmform keys init`
names after the identity: `ca.pem`, `<cn>.pem`, `<cn>.key` or `<cn>.password`), so an
agent is healthy when the swarm can see it *and* its credentials are accepted. `session` is
the probe of a service that only listens to the swarm (monitor, operator): a `tcp` connect
to a TLS router never handshakes, and the router logs every such connection.

Why a liveliness query for agents (not "the process exists"): an agent is healthy when the
swarm can see it, i.e. its Zenoh liveliness token is reachable through the router — the same
signal its neighbours and the operator use. Why `listening` for a MAVLink simvehicle (not a
connect): its `tcpin` server serves one client; a probe's connection would either take that
slot before the agent does or queue unaccepted behind it until the backlog is full. Reading
the kernel's socket table disturbs nothing. Exit code 0 healthy, 1 not.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import zenoh


def _host_port(endpoint: str) -> tuple[str, int]:
    address = endpoint.split("/", 1)[-1]
    host, _, port = address.rpartition(":")
    return host.strip("[]"), int(port)


def tcp_ok(endpoint: str, timeout_s: float) -> bool:
    host, port = _host_port(endpoint)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def listening_ok(port: int, tables: tuple[str, ...] = ("/proc/net/tcp", "/proc/net/tcp6")) -> bool:
    """Some socket of this network namespace is in TCP state LISTEN (0A) on `port`."""
    for table in tables:
        try:
            with open(table, encoding="ascii") as rows:
                next(rows, None)  # header
                for row in rows:
                    fields = row.split()
                    local, state = fields[1], fields[3]
                    if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:
                        return True
        except OSError:
            continue
    return False


def probe_session_config(connect: str, timeout_s: float) -> dict[str, Any]:
    """The Zenoh settings of a probe's session: a client of `connect`, nothing else.

    Built here rather than by `swarmform.config.network.zenoh_config`, because importing
    the config package (pydantic models, numpy through swarmform.core) costs ~0.4 s of CPU,
    and compose runs this probe for every agent every few seconds, the agents' probes in
    step: four of them took a 2-core machine's CPU for ~1 s each interval, beside the
    agents' control loops. This probe costs ~0.06 s. What the session must share with the
    swarm's is kept: client mode, no multicast scouting, no listening.
    """
    return {
        "mode": "client",
        "connect": {"endpoints": [connect], "timeout_ms": max(1, round(timeout_s * 1000.0))},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }


@dataclass(frozen=True)
class ProbeIdentity:
    """Who a probe is on a secured swarm: its mode, key directory and identity (CN).
    The same settings `swarmform.security.session` makes for the service itself, built
    from the key directory's naming convention without importing it (see above)."""

    mode: str
    key_dir: str
    cn: str

    def apply(self, settings: dict[str, Any]) -> dict[str, Any]:
        key_dir = Path(self.key_dir)
        if self.mode == "mtls":
            settings["connect"]["endpoints"] = [
                "tls/" + e.removeprefix("tcp/") for e in settings["connect"]["endpoints"]
            ]
            tls = {
                "root_ca_certificate": str(key_dir / "ca.pem"),
                "connect_certificate": str(key_dir / f"{self.cn}.pem"),
                "connect_private_key": str(key_dir / f"{self.cn}.key"),
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
            settings["transport"] = {"link": {"protocols": ["tls"], "tls": tls}}
        elif self.mode == "usrpwd":
            password = (key_dir / f"{self.cn}.password").read_text(encoding="utf-8").strip()
            usrpwd = {"user": self.cn, "password": password}
            settings["transport"] = {"auth": {"usrpwd": usrpwd}}
        return settings


def _open(connect: str, timeout_s: float, identity: ProbeIdentity | None) -> zenoh.Session:
    import zenoh

    settings = probe_session_config(connect, timeout_s)
    if identity is not None:
        settings = identity.apply(settings)
    return zenoh.open(zenoh.Config.from_json5(json.dumps(settings)))


def session_ok(connect: str, timeout_s: float, identity: ProbeIdentity | None = None) -> bool:
    """A client session opens: the router answers and accepts these credentials."""
    _open(connect, timeout_s, identity).close()  # type: ignore[no-untyped-call]
    return True


def alive_ok(
    connect: str,
    swarm: str,
    agent_id: str,
    timeout_s: float,
    identity: ProbeIdentity | None = None,
) -> bool:
    from swarmform.transport import keys

    session = _open(connect, timeout_s, identity)
    try:
        replies = session.liveliness().get(keys.alive_key(swarm, agent_id), timeout=timeout_s)
        return any(reply.ok is not None for reply in replies)
    finally:
        session.close()  # type: ignore[no-untyped-call]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m swarmform.deploy.health")
    sub = parser.add_subparsers(dest="probe", required=True)
    tcp = sub.add_parser("tcp")
    tcp.add_argument("endpoint")
    listening = sub.add_parser("listening")
    listening.add_argument("port", help="a port, or an endpoint ending in :PORT")
    alive = sub.add_parser("alive")
    alive.add_argument("--swarm", required=True)
    alive.add_argument("--id", required=True, dest="agent_id")
    session = sub.add_parser("session")
    for probe in (alive, session):
        probe.add_argument("--connect", required=True)
        probe.add_argument("--security", choices=("none", "usrpwd", "mtls"), default="none")
        probe.add_argument("--key-dir", default=None)
        probe.add_argument("--identity", default=None, metavar="CN")
    parser.add_argument("--timeout", type=float, default=3.0)
    args = parser.parse_args(argv)
    try:
        if args.probe == "tcp":
            ok = tcp_ok(args.endpoint, args.timeout)
        elif args.probe == "listening":
            ok = listening_ok(int(args.port.rpartition(":")[2]))
        else:
            identity = None
            if args.security != "none":
                if args.key_dir is None or args.identity is None:
                    parser.error(f"--security {args.security} needs --key-dir and --identity")
                identity = ProbeIdentity(args.security, args.key_dir, args.identity)
            if args.probe == "session":
                ok = session_ok(args.connect, args.timeout, identity)
            else:
                ok = alive_ok(args.connect, args.swarm, args.agent_id, args.timeout, identity)
    except Exception as exc:  # a probe reports, it does not crash
        print(f"unhealthy: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print("healthy" if ok else "unhealthy")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
