"""The swarm bus: one Zenoh session per process, typed publish/subscribe, liveliness.

Opening one (``net`` is ``SwarmformConfig.network``, ``swarm`` is ``SwarmConfig.name``):
  * peer mode: ``Bus(net, swarm=name, node_id=agent_id, listen=["tcp/127.0.0.1:<own port>"])``
    with ``net.connect`` naming at least one other peer's listen endpoint. Zenoh peers in the
    default peer_to_peer routing do NOT relay for each other, so every pair must end up
    directly connected: gossip scouting (on by default) completes the mesh from one
    rendezvous, but only for peers that *listen* on an endpoint gossip can advertise (an
    explicit 127.0.0.1 one -- never tcp/[::]:0, which would advertise every interface).
  * client mode: ``NetworkConfig(mode="client", connect=["tcp/127.0.0.1:7447"])`` against a
    ``swarmform router``; clients never listen.
  * secured (mTLS/usrpwd, access control): pass the ready-built ``zenoh.Config`` of this
    process's identity (``swarmform.security.session_config``) instead of a NetworkConfig;
    the bus opens it as it is.
Members: ``members`` (the swarm config's agent ids, as plain strings: the transport does not
import config models) makes the bus drop every state and telemetry sample whose key names
another id *before* its payload is even copied out of Zenoh, counted as ``non_member``, and
ignore liveliness tokens of other ids (also ``non_member``), so neither a flood from a
non-member nor a stream of fake tokens reaches a decoder, a link emulator or a table.
Subscriptions: one Zenoh subscriber per message kind, fanned out to every callback given for
that kind, so a sample is decoded once (and offered to its emulated link once).

Threading model (read this before writing a callback):
  * Zenoh invokes subscription callbacks on its own threads (several, concurrently, with the
    GIL held). The callbacks given to ``subscribe_*`` therefore run on Zenoh threads. They must
    be quick and thread-safe: store the latest value under a lock and return; do the real work
    in the agent loop. Blocking in a callback stalls Zenoh's delivery of everything else.
  * Exceptions raised by a delivered callback are caught here, counted in
    ``callback_errors`` and logged (rate-limited); they never reach Zenoh, which would only
    print "callback error" and a traceback to stderr and carry on, uncounted.
  * With link emulation, received payloads are only queued in the callback; ``pump(now_s)``
    (called by the agent each tick, on the agent's thread) delivers the due ones, so the
    delivered callbacks then run on the *caller's* thread.
  * ``publish`` may be called from any thread (Zenoh publishers are thread-safe); mode
    commands use CongestionControl.BLOCK and can block briefly when the link is congested.
  * Never call ``close()`` from inside a callback (Zenoh waits for running callbacks).

Rejected payloads (see ``codec.decode``), and non-members, are counted by reason in
``rejections`` and logged at
the 1st, 10th, 100th, ... occurrence of each reason, so a hostile flood cannot flood the log and
no clock is needed for the rate limit.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import zenoh

from swarmform.config.network import NetworkConfig, zenoh_config
from swarmform.transport import keys
from swarmform.transport.codec import Rejection, RejectionCounter, RejectReason, decode, encode
from swarmform.transport.keys import KeyKind
from swarmform.transport.messages import (
    AgentState,
    Message,
    ModeCommand,
    RateCommand,
    Telemetry,
)
from swarmform.transport.schema import SCHEMAS, Priority, QoS, schema_of

OPERATOR_LINK_SRC = "operator"
"""Source id used to look up the emulated link for operator commands (their keys carry no id)."""

_KIND_TAGS: dict[KeyKind, bytes] = {kind: kind.value[:1].encode() for kind in SCHEMAS}
"""One byte in front of an emulated link's payload says which kind it is (the key is gone)."""
_TAG_KINDS: dict[int, KeyKind] = {tag[0]: kind for kind, tag in _KIND_TAGS.items()}
assert len(_TAG_KINDS) == len(_KIND_TAGS), "message kinds need distinct first letters"


class NowSource(Protocol):
    """Anything with ``now_s()`` (e.g. ``swarmform.runtime.clock.Clock``)."""

    def now_s(self) -> float: ...


class EmulatedLink(Protocol):
    """One directed emulated link (``swarmform.netem.LinkEmulator`` satisfies this)."""

    def offer(self, payload: bytes, now_s: float) -> None: ...

    def pop_due(self, now_s: float) -> list[bytes]: ...


LinkHook = Callable[[str, str], EmulatedLink]
"""(src_id, dst_id) -> the emulated link from src to dst; called once per directed link."""

StateCallback = Callable[[AgentState], None]
TelemetryCallback = Callable[[Telemetry], None]
RateCallback = Callable[[RateCommand], None]
ModeCallback = Callable[[ModeCommand], None]
RawCallback = Callable[[str, bytes, float | None], None]
"""(key, payload, zenoh_time_s): zenoh_time_s is the sample's HLC timestamp as Unix seconds,
None when the sample carries no timestamp."""
LivelinessCallback = Callable[[str, bool], None]


def _is_power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


_PRIORITIES: dict[Priority, zenoh.Priority] = {
    Priority.REAL_TIME: zenoh.Priority.REAL_TIME,
    Priority.INTERACTIVE_HIGH: zenoh.Priority.INTERACTIVE_HIGH,
    Priority.DATA: zenoh.Priority.DATA,
}


def zenoh_qos(qos: QoS) -> dict[str, Any]:
    """``declare_publisher`` keyword arguments for a stream's QoS (see ``transport.schema``)."""
    return {
        "congestion_control": (
            zenoh.CongestionControl.BLOCK
            if qos.block_when_congested
            else zenoh.CongestionControl.DROP
        ),
        "reliability": (
            zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT
        ),
        "priority": _PRIORITIES[qos.priority],
        "express": qos.express,
    }


class Bus:
    """One process's connection to one swarm's key space.

    ``net``: the NetworkConfig to build a plain session from, or a ready-built zenoh.Config
    (a secured process's, from ``swarmform.security``), opened as it is.
    ``node_id`` is this process's id: the agent id for agents (it must match the
    ``sender_id`` of everything it publishes), or e.g. ``"operator"`` / ``"monitor"``.
    ``listen`` overrides ``net.listen`` for this process (peer mode; NetworkConfig only).
    ``link_emulation`` with ``clock`` enables receive-side emulation of state and operator
    links (see ``pump``). ``members``: the swarm's agent ids (see the module doc); None
    accepts any id. Opening fails with ``zenoh.ZError`` if Zenoh cannot start (e.g. client
    mode, no router, or a TLS handshake refused).
    """

    def __init__(
        self,
        net: NetworkConfig | zenoh.Config,
        *,
        swarm: str,
        node_id: str,
        listen: list[str] | None = None,
        link_emulation: LinkHook | None = None,
        clock: NowSource | None = None,
        logger: logging.Logger | None = None,
        members: Iterable[str] | None = None,
    ) -> None:
        if link_emulation is not None and clock is None:
            raise ValueError("link_emulation needs a clock (offer() is stamped on receipt)")
        if isinstance(net, zenoh.Config) and listen is not None:
            raise ValueError("listen belongs in the ready-built zenoh.Config")
        self.swarm = keys.validate_name(swarm, "swarm name")
        self.node_id = keys.validate_name(node_id, "node id")
        self.members: frozenset[str] | None = (
            None
            if members is None
            else frozenset(keys.validate_name(m, "member id") for m in members)
        )
        # Exact key -> sender id of every member's stream: one dict lookup decides, before
        # anything else is done with a sample, whether its sender is a member at all.
        self._member_keys: dict[KeyKind, dict[str, str]] = {
            kind: (
                {}
                if self.members is None
                else {keys.agent_key(self.swarm, m, kind): m for m in self.members}
            )
            for kind in keys.AGENT_KINDS
        }
        self.rejections = RejectionCounter()
        """Rejected payloads by reason (codec.RejectReason values)."""
        self.callback_errors = RejectionCounter()
        """Exceptions raised by delivered callbacks, by key kind."""
        self.own_samples = 0
        """Samples on this node's own agent keys that reached the callbacks (dropped)."""
        self._log = logger if logger is not None else logging.getLogger(__name__)
        self._hook = link_emulation
        self._clock = clock
        self._lock = threading.Lock()  # guards the entity lists and _closed
        self._emu_lock = threading.Lock()  # guards the emulated links (offer vs pop_due)
        self._links: dict[str, EmulatedLink] = {}
        self._deliveries: dict[KeyKind, tuple[Callable[[Message], None], ...]] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber[Any]] = []
        self._tokens: dict[str, zenoh.LivelinessToken] = {}
        self._closed = False
        config = net if isinstance(net, zenoh.Config) else zenoh_config(net, listen)
        self._session = zenoh.open(config)

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """True once ``close()`` was called."""
        return self._closed

    @property
    def zid(self) -> str:
        """This session's Zenoh id (hex), for logs."""
        return str(self._session.zid())

    def connected_peer_count(self) -> int:
        """Number of Zenoh peers plus routers currently connected (diagnostics, tests)."""
        info = self._session.info
        return len(info.peers_zid()) + len(info.routers_zid())

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent, never raises ZError."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities: list[Any] = [*self._tokens.values(), *self._subscribers]
            entities.extend(self._publishers.values())
            self._tokens.clear()
            self._subscribers.clear()
            self._publishers.clear()
        for entity in entities:
            try:
                entity.undeclare()
            except Exception as exc:  # e.g. already undeclared; closing must go on
                self._log.debug("undeclare failed: %s", exc)
        try:
            self._session.close()  # type: ignore[no-untyped-call]
        except Exception as exc:
            self._log.warning("zenoh session close failed: %s", exc)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")

    # ------------------------------------------------------------------ publishing

    def publish(self, msg: Message) -> None:
        """Encode and publish ``msg`` on its key with its kind's QoS.

        Agent messages (state, telemetry) go to the key of ``msg.sender_id``, which must be
        this bus's ``node_id`` (receivers reject mismatches anyway; failing here finds the
        bug at the sender).
        """
        self._check_open()
        if msg.sender_id != self.node_id:
            raise ValueError(f"sender_id {msg.sender_id!r} is not this node {self.node_id!r}")
        schema = schema_of(msg)
        self._publisher(schema.key(self.swarm, msg.sender_id), schema.qos).put(encode(msg))

    def _publisher(self, key: str, qos: QoS) -> zenoh.Publisher:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._session.declare_publisher(key, **zenoh_qos(qos))
                self._publishers[key] = pub
            return pub

    # ------------------------------------------------------------------ subscribing

    def subscribe_states(self, callback: StateCallback) -> None:
        """Deliver every other agent's AgentState of this swarm (own samples are skipped)."""

        def deliver(msg: Message) -> None:
            if isinstance(msg, AgentState):
                callback(msg)

        self._subscribe(keys.all_states_key(self.swarm), KeyKind.STATE, deliver)

    def subscribe_telemetry(self, callback: TelemetryCallback) -> None:
        """Deliver every other agent's Telemetry of this swarm (for monitors)."""

        def deliver(msg: Message) -> None:
            if isinstance(msg, Telemetry):
                callback(msg)

        self._subscribe(keys.all_telemetry_key(self.swarm), KeyKind.TELEMETRY, deliver)

    def subscribe_operator(self, rate_cb: RateCallback, mode_cb: ModeCallback) -> None:
        """Deliver the operator's RateCommand and ModeCommand streams."""

        def deliver_rate(msg: Message) -> None:
            if isinstance(msg, RateCommand):
                rate_cb(msg)

        def deliver_mode(msg: Message) -> None:
            if isinstance(msg, ModeCommand):
                mode_cb(msg)

        self._subscribe(keys.rate_key(self.swarm), KeyKind.RATE, deliver_rate)
        self._subscribe(keys.mode_key(self.swarm), KeyKind.MODE, deliver_mode)

    def subscribe_all(self, raw_callback: RawCallback) -> None:
        """Deliver every sample of this swarm's key space undecoded (recorders, monitors).

        No validation and no link emulation: a recorder must see exactly what was sent, by
        members (agent keys of other ids are dropped and counted as ``non_member``).
        """

        agent_prefix = f"{keys.PREFIX}/{self.swarm}/agent/"

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                if sample.kind != zenoh.SampleKind.PUT:
                    return
                key = str(sample.key_expr)
                if (
                    self.members is not None
                    and key.startswith(agent_prefix)
                    and key[len(agent_prefix) :].partition("/")[0] not in self.members
                ):
                    self._non_member(key)
                    return
                ts = sample.timestamp
                time_s = None if ts is None else ts.get_time_as_ntp64().as_secs_f64()
                raw_callback(key, sample.payload.to_bytes(), time_s)
            except Exception:
                self._callback_failed("raw")

        self._declare_subscriber(keys.swarm_space_key(self.swarm), on_sample)

    def _subscribe(self, key_expr: str, kind: KeyKind, deliver: Callable[[Message], None]) -> None:
        """Add ``deliver`` to the fan-out of ``kind``; the first one declares the subscriber.

        One Zenoh subscriber per kind (not per callback) so that each sample is decoded once
        and, with link emulation, offered to its link exactly once.
        """
        with self._lock:
            self._check_open()
            known = self._deliveries.get(kind)
            # Copy-on-write tuple: Zenoh threads read it without taking the lock.
            self._deliveries[kind] = (*(known or ()), deliver)
            if known is not None:
                return

            def on_sample(sample: zenoh.Sample) -> None:
                try:
                    self._on_sample(sample, kind)
                except Exception:  # must never escape into Zenoh
                    self._callback_failed(kind.value)

            # An agent key's publications of this session are our own: Zenoh does not hand
            # them to Python at all (1 of N state samples, each a GIL-taking callback).
            origin = zenoh.Locality.REMOTE if kind in keys.AGENT_KINDS else zenoh.Locality.ANY
            self._subscribers.append(
                self._session.declare_subscriber(key_expr, on_sample, allowed_origin=origin)
            )

    def _declare_subscriber(self, key_expr: str, on_sample: Callable[[zenoh.Sample], None]) -> None:
        with self._lock:
            self._check_open()
            self._subscribers.append(self._session.declare_subscriber(key_expr, on_sample))

    def _on_sample(self, sample: zenoh.Sample, kind: KeyKind) -> None:
        """Runs on a Zenoh thread: check the key (a non-member's costs one dict lookup and a
        count), then emulate or decode and deliver."""
        if self._closed or sample.kind != zenoh.SampleKind.PUT:
            return
        key = str(sample.key_expr)
        members = self._member_keys.get(kind)
        src: str | None
        if self.members is not None and members is not None:
            # The subscription's wildcard already fixed swarm and kind: an unknown exact key
            # is another id's (or no valid id's) stream.
            src = members.get(key)
            if src is None:
                self._non_member(key)
                return
        else:
            parsed = keys.parse_key(key)
            if parsed is None or parsed.kind is not kind or parsed.swarm != self.swarm:
                self._reject(Rejection(RejectReason.BAD_KEY, f"unexpected key {key[:200]!r}"))
                return
            src = parsed.agent_id
        if src == self.node_id:
            self.own_samples += 1  # another session under our id (ours are not delivered)
            return
        payload = sample.payload.to_bytes()
        if self._hook is not None and self._clock is not None:
            link_src = src if src is not None else OPERATOR_LINK_SRC
            with self._emu_lock:
                link = self._links.get(link_src)
                if link is None:
                    link = self._hook(link_src, self.node_id)
                    self._links[link_src] = link
                link.offer(_KIND_TAGS[kind] + payload, self._clock.now_s())
            return
        self._decode_and_deliver(kind, payload, src)

    def _decode_and_deliver(self, kind: KeyKind, payload: bytes, key_sender_id: str | None) -> bool:
        """Decode once, then hand the message to every callback of ``kind``; False if rejected."""
        result = decode(kind, payload, key_sender_id)
        if isinstance(result, Rejection):
            self._reject(result)
            return False
        for deliver in self._deliveries.get(kind, ()):
            try:
                deliver(result)
            except Exception:
                self._callback_failed(kind.value)
        return True

    def pump(self, now_s: float) -> int:
        """Deliver emulated-link payloads whose delivery time has come; returns how many.

        Call once per tick from the agent loop with the same clock the bus was given. The
        callbacks run on the calling thread. A no-op without link emulation.
        """
        if self._hook is None:
            return 0
        due: list[tuple[str, bytes]] = []
        with self._emu_lock:
            for src, link in self._links.items():
                due.extend((src, p) for p in link.pop_due(now_s))
        delivered = 0
        for src, tagged in due:
            kind = _TAG_KINDS.get(tagged[0]) if tagged else None
            if kind is None:  # the emulator corrupted our tag byte
                self._reject(Rejection(RejectReason.MALFORMED, "emulated payload lost its tag"))
                continue
            key_sender = src if kind in keys.AGENT_KINDS else None
            if self._decode_and_deliver(kind, tagged[1:], key_sender):
                delivered += 1
        return delivered

    # ------------------------------------------------------------------ liveliness

    def declare_liveliness(self, agent_id: str) -> None:
        """Declare the liveliness token of ``agent_id``; it vanishes when this session dies.

        Idempotent per id; undeclared by ``close()``.
        """
        key = keys.alive_key(self.swarm, agent_id)
        with self._lock:
            self._check_open()
            if key not in self._tokens:
                self._tokens[key] = self._session.liveliness().declare_token(key)

    def subscribe_liveliness(self, on_change: LivelinessCallback) -> None:
        """Report (agent_id, alive) on every token appearance/disappearance in this swarm.

        Only members' tokens are reported (when the bus has ``members``), so the table a
        caller keeps is bounded by the swarm's size. Declared with history=True, so agents
        already alive are reported at once. A token
        disappears when its owner undeclares it, closes, is killed (TCP reset), or stops
        answering for one lease (``NetworkConfig.liveliness_lease_s`` of the owner).
        """

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                key = str(sample.key_expr)
                parsed = keys.parse_key(key)
                if parsed is None or parsed.kind is not KeyKind.ALIVE or parsed.agent_id is None:
                    self._reject(Rejection(RejectReason.BAD_KEY, "bad liveliness key"))
                    return
                if self.members is not None and parsed.agent_id not in self.members:
                    self._non_member(key)
                    return
                on_change(parsed.agent_id, sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                self._callback_failed(KeyKind.ALIVE.value)

        with self._lock:
            self._check_open()
            self._subscribers.append(
                self._session.liveliness().declare_subscriber(
                    keys.all_alive_key(self.swarm), on_sample, history=True
                )
            )

    # ------------------------------------------------------------------ accounting

    def _reject(self, rejection: Rejection) -> None:
        n = self.rejections.record(rejection)
        if _is_power_of_ten(n):
            self._log.warning(
                "bus %s/%s rejected payload (%s, %d so far): %s",
                self.swarm,
                self.node_id,
                rejection.reason.value,
                n,
                rejection.detail,
            )

    def _non_member(self, key: str) -> None:
        """Count a sample or token of a non-member; no Rejection (nor its detail string) is
        built unless this count is logged, so a flood costs a dict update per sample."""
        n = self.rejections.add(RejectReason.NON_MEMBER.value)
        if _is_power_of_ten(n):
            self._log.warning(
                "bus %s/%s dropped a non-member's sample (%d so far): key %r",
                self.swarm,
                self.node_id,
                n,
                key[:200],
            )

    def _callback_failed(self, where: str) -> None:
        n = self.callback_errors.add(where)
        if _is_power_of_ten(n):
            self._log.exception(
                "bus %s/%s: %s callback raised (%d so far)", self.swarm, self.node_id, where, n
            )
