"""Codec: round trips, every rejection reason, and fuzzing (decode never raises). Bytes only."""

from __future__ import annotations

import math
import threading
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmform.transport.codec import (
    MAX_PAYLOAD_BYTES,
    Rejection,
    RejectionCounter,
    RejectReason,
    decode,
    encode,
    kind_of,
)
from swarmform.transport.keys import KeyKind
from swarmform.transport.messages import (
    SCHEMA_VERSION,
    AgentState,
    Message,
    ModeCommand,
    NeighbourStatus,
    RateCommand,
    Telemetry,
)


def make_state(**overrides: Any) -> AgentState:
    fields: dict[str, Any] = {
        "sender_id": "a1",
        "seq": 7,
        "sent_time_s": 12.5,
        "eta": (0.1, 1.0, 1.5, -3.0, 4.25),
        "position_m": (-2.0, 3.5),
        "covariance_m2": (0.04, 0.01, 0.09),
        "radius_m": 0.3,
        "mode": "flying",
        "healthy": True,
        "airborne": True,
    }
    fields.update(overrides)
    return AgentState(**fields)


def make_telemetry() -> Telemetry:
    return Telemetry(
        sender_id="a2",
        seq=3,
        sent_time_s=100.0,
        mode="hold",
        armed=True,
        airborne=False,
        tick=1234,
        missed_ticks=2,
        tick_jitter_p99_s=0.0015,
        neighbours={
            "a1": NeighbourStatus(alive=True, age_s=0.05, stale=False),
            "a3": NeighbourStatus(alive=False, age_s=3.0, stale=True),
        },
        links={"a1": {"sent": 10, "delivered": 9, "dropped": 1, "mean_delay_s": 0.1}},
        min_margin_m=0.42,
        constraint_active=True,
        infeasible=False,
        projection_acted=True,
        speed_limited=False,
        last_mode_seq_acked=5,
        operator_failsafe=False,
        warnings=("neighbour a3 stale",),
        rejected={"non_finite": 2},
    )


SAMPLES: list[tuple[KeyKind, str | None, Message]] = [
    (KeyKind.STATE, "a1", make_state()),
    (
        KeyKind.RATE,
        None,
        RateCommand(
            sender_id="operator", seq=0, sent_time_s=1.0, eta_rate=(0, 0, 0, 0.5, 0), deadman=True
        ),
    ),
    (
        KeyKind.MODE,
        None,
        ModeCommand(
            sender_id="operator",
            seq=4,
            sent_time_s=2.0,
            command="shape",
            shape="circle",
            effective_time_s=3.5,
        ),
    ),
    (KeyKind.MODE, None, ModeCommand(sender_id="op", seq=5, sent_time_s=2.0, command="estop")),
    (KeyKind.TELEMETRY, "a2", make_telemetry()),
    (
        KeyKind.TELEMETRY,
        "a2",
        Telemetry(
            sender_id="a2",
            seq=0,
            sent_time_s=0.0,
            mode="idle",
            armed=False,
            airborne=False,
            tick=0,
            missed_ticks=0,
            tick_jitter_p99_s=0.0,
        ),
    ),
]


def wire(msg: Message) -> dict[str, Any]:
    obj = msgpack.unpackb(encode(msg), raw=False)
    assert isinstance(obj, dict)
    return obj


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)  # type: ignore[no-any-return]


def reason_of(kind: KeyKind, payload: bytes, key_sender: str | None = "a1") -> RejectReason:
    result = decode(kind, payload, key_sender)
    assert isinstance(result, Rejection), result
    return result.reason


@pytest.mark.parametrize(("kind", "key_sender", "msg"), SAMPLES)
def test_round_trip_is_exact(kind: KeyKind, key_sender: str | None, msg: Message) -> None:
    assert kind_of(msg) is kind
    assert decode(kind, encode(msg), key_sender) == msg


def test_wire_layout_is_a_map_with_kind_and_header() -> None:
    obj = wire(make_state())
    assert obj["kind"] == "state"
    assert obj["schema"] == SCHEMA_VERSION
    assert obj["eta"] == [0.1, 1.0, 1.5, -3.0, 4.25]
    assert set(obj) >= {"schema", "sender_id", "seq", "sent_time_s"}


def test_numpy_helpers() -> None:
    state = make_state()
    np.testing.assert_array_equal(state.eta_array, np.array(state.eta))
    cov = state.covariance_matrix_m2
    assert cov.shape == (2, 2) and cov[0, 1] == cov[1, 0] == 0.01


def test_integers_are_accepted_as_floats() -> None:
    obj = wire(make_state())
    obj["eta"] = [0, 1, 1, 0, 0]
    obj["sent_time_s"] = 3
    result = decode(KeyKind.STATE, pack(obj), "a1")
    assert isinstance(result, AgentState)
    assert result.eta == (0.0, 1.0, 1.0, 0.0, 0.0) and isinstance(result.eta[0], float)


def mutated(msg: Message, **changes: Any) -> bytes:
    obj = wire(msg)
    for name, value in changes.items():
        if value is _DELETE:
            del obj[name]
        else:
            obj[name] = value
    return pack(obj)


_DELETE = object()


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"schema": 2}, RejectReason.WRONG_SCHEMA),
        ({"schema": 0}, RejectReason.WRONG_SCHEMA),
        ({"schema": True}, RejectReason.WRONG_SCHEMA),
        ({"schema": _DELETE}, RejectReason.MISSING_FIELD),
        ({"kind": "rate"}, RejectReason.WRONG_KIND),
        ({"kind": _DELETE}, RejectReason.MISSING_FIELD),
        ({"radius_m": _DELETE}, RejectReason.MISSING_FIELD),
        ({"bonus": 1}, RejectReason.EXTRA_FIELD),
        ({"seq": -1}, RejectReason.NEGATIVE_SEQ),
        ({"seq": 1.5}, RejectReason.WRONG_TYPE),
        ({"seq": True}, RejectReason.WRONG_TYPE),
        ({"eta": [0.0, 1.0, float("nan"), 0.0, 0.0]}, RejectReason.NON_FINITE),
        ({"eta": [0.0, 1.0, 1.0, float("inf"), 0.0]}, RejectReason.NON_FINITE),
        ({"sent_time_s": float("-inf")}, RejectReason.NON_FINITE),
        ({"eta": [0.0, 1.0, 1.0, 0.0]}, RejectReason.WRONG_SHAPE),
        ({"eta": [0.0, 1.0, 1.0, 0.0, 0.0, 0.0]}, RejectReason.WRONG_SHAPE),
        ({"position_m": [1.0]}, RejectReason.WRONG_SHAPE),
        ({"covariance_m2": [[1.0, 0.0], [0.0, 1.0]]}, RejectReason.WRONG_SHAPE),
        ({"eta": "12345"}, RejectReason.WRONG_TYPE),
        ({"eta": [0.0, 1.0, "x", 0.0, 0.0]}, RejectReason.WRONG_TYPE),
        ({"eta": [0.0, 1.0, True, 0.0, 0.0]}, RejectReason.WRONG_TYPE),
        ({"covariance_m2": [0.0, 0.0, 1.0]}, RejectReason.BAD_COVARIANCE),
        ({"covariance_m2": [1.0, 0.0, -1.0]}, RejectReason.BAD_COVARIANCE),
        ({"covariance_m2": [1.0, 2.0, 1.0]}, RejectReason.BAD_COVARIANCE),
        ({"covariance_m2": [1.0, 1.0, 1.0]}, RejectReason.BAD_COVARIANCE),
        ({"radius_m": 0.0}, RejectReason.INVALID_VALUE),
        ({"healthy": 1}, RejectReason.WRONG_TYPE),
        ({"mode": 3}, RejectReason.WRONG_TYPE),
        ({"mode": "a/b"}, RejectReason.INVALID_VALUE),
        ({"sender_id": "a2"}, RejectReason.SENDER_MISMATCH),
        ({"sender_id": "*"}, RejectReason.INVALID_VALUE),
        ({"sender_id": b"a1"}, RejectReason.WRONG_TYPE),
    ],
)
def test_state_rejections(changes: dict[str, Any], reason: RejectReason) -> None:
    assert reason_of(KeyKind.STATE, mutated(make_state(), **changes)) is reason


def test_mode_command_rejections() -> None:
    msg = ModeCommand(sender_id="op", seq=1, sent_time_s=0.0, command="land")
    assert reason_of(KeyKind.MODE, mutated(msg, command="selfdestruct"), None) is (
        RejectReason.UNKNOWN_MODE_COMMAND
    )
    assert reason_of(KeyKind.MODE, mutated(msg, command=1), None) is RejectReason.WRONG_TYPE
    assert reason_of(KeyKind.MODE, mutated(msg, command="shape"), None) is (
        RejectReason.INVALID_VALUE
    )
    assert reason_of(KeyKind.MODE, mutated(msg, effective_time_s=float("nan")), None) is (
        RejectReason.NON_FINITE
    )


def test_telemetry_nested_rejections() -> None:
    msg = make_telemetry()
    bad_neighbour = {"a1": {"alive": True, "age_s": 0.1}}
    assert reason_of(KeyKind.TELEMETRY, mutated(msg, neighbours=bad_neighbour), "a2") is (
        RejectReason.MISSING_FIELD
    )
    nan_link = {"a1": {"sent": float("nan")}}
    assert reason_of(KeyKind.TELEMETRY, mutated(msg, links=nan_link), "a2") is (
        RejectReason.NON_FINITE
    )
    assert reason_of(KeyKind.TELEMETRY, mutated(msg, rejected={"x": -1}), "a2") is (
        RejectReason.INVALID_VALUE
    )
    assert reason_of(KeyKind.TELEMETRY, mutated(msg, warnings=[1]), "a2") is (
        RejectReason.WRONG_TYPE
    )
    assert reason_of(KeyKind.TELEMETRY, mutated(msg, min_margin_m=math.inf), "a2") is (
        RejectReason.NON_FINITE
    )


def test_payload_level_rejections() -> None:
    good = encode(make_state())
    assert reason_of(KeyKind.STATE, b"") is RejectReason.MALFORMED
    assert reason_of(KeyKind.STATE, b"\xc1") is RejectReason.MALFORMED  # never-used byte
    assert reason_of(KeyKind.STATE, good[:-3]) is RejectReason.MALFORMED
    assert reason_of(KeyKind.STATE, good + b"\x00") is RejectReason.MALFORMED  # trailing data
    assert reason_of(KeyKind.STATE, pack([1, 2, 3])) is RejectReason.NOT_A_MAP
    assert reason_of(KeyKind.STATE, pack({1: 2, "kind": "state"})) is RejectReason.MISSING_FIELD
    int_key = wire(make_state())
    int_key[1] = 2  # type: ignore[index]
    assert reason_of(KeyKind.STATE, pack(int_key)) is RejectReason.EXTRA_FIELD
    assert reason_of(KeyKind.ALIVE, good) is RejectReason.WRONG_KIND
    assert reason_of(KeyKind.RATE, good) is RejectReason.WRONG_KIND


def test_oversized_payload_is_rejected_before_unpacking() -> None:
    # A valid msgpack string just over the limit: only the size check can reject it.
    huge = pack("x" * MAX_PAYLOAD_BYTES)
    assert len(huge) > MAX_PAYLOAD_BYTES
    assert reason_of(KeyKind.STATE, huge) is RejectReason.OVERSIZED
    assert reason_of(KeyKind.STATE, b"\x00" * 1_000_000) is RejectReason.OVERSIZED


def test_unpack_limits_stop_small_payloads_declaring_huge_containers() -> None:
    # array32 header declaring 2**31 items in 5 bytes; map32 likewise; str32 likewise.
    for header in (b"\xdd\x7f\xff\xff\xff", b"\xdf\x7f\xff\xff\xff", b"\xdb\x7f\xff\xff\xff"):
        assert reason_of(KeyKind.STATE, header) is RejectReason.MALFORMED
    too_many = pack({"kind": "state", "eta": list(range(1000))})
    assert reason_of(KeyKind.STATE, too_many) is RejectReason.MALFORMED
    ext = msgpack.packb(msgpack.ExtType(5, b"abc"))
    assert reason_of(KeyKind.STATE, ext) is RejectReason.MALFORMED
    deep = b"\x91" * 60_000 + b"\xc0"  # 60k nested one-element arrays
    assert reason_of(KeyKind.STATE, deep) in (RejectReason.MALFORMED, RejectReason.NOT_A_MAP)


def test_rejection_counter_is_thread_safe() -> None:
    counter = RejectionCounter()
    per_thread = 5_000

    def work() -> None:
        for _ in range(per_thread):
            counter.add("malformed")
            counter.record(Rejection(RejectReason.NON_FINITE, ""))

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counter.snapshot() == {"malformed": 4 * per_thread, "non_finite": 4 * per_thread}
    assert counter.total() == 8 * per_thread
    assert counter.get("oversized") == 0


# ------------------------------------------------------------------------------- fuzzing

KINDS = st.sampled_from([KeyKind.STATE, KeyKind.RATE, KeyKind.MODE, KeyKind.TELEMETRY])
FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(kind=KINDS, payload=st.binary(max_size=2048), sender=st.sampled_from(["a1", None]))
def test_random_bytes_never_raise(kind: KeyKind, payload: bytes, sender: str | None) -> None:
    result = decode(kind, payload, sender)
    assert isinstance(result, Rejection | AgentState | RateCommand | ModeCommand | Telemetry)


@st.composite
def byte_mutations(draw: st.DrawFn) -> tuple[KeyKind, str | None, bytes]:
    kind, sender, msg = draw(st.sampled_from(SAMPLES))
    data = bytearray(encode(msg))
    for _ in range(draw(st.integers(min_value=1, max_value=8))):
        op = draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate"]))
        i = draw(st.integers(min_value=0, max_value=max(0, len(data) - 1)))
        if op == "flip" and data:
            data[i] ^= 1 << draw(st.integers(min_value=0, max_value=7))
        elif op == "set" and data:
            data[i] = draw(st.integers(min_value=0, max_value=255))
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and data:
            del data[i]
        elif op == "truncate":
            del data[i:]
    return kind, sender, bytes(data)


@FUZZ
@given(byte_mutations())
def test_mutated_valid_payloads_never_raise(case: tuple[KeyKind, str | None, bytes]) -> None:
    kind, sender, payload = case
    result = decode(kind, payload, sender)
    if not isinstance(result, Rejection):
        # Anything accepted must satisfy the invariants the controller relies on.
        assert kind_of(result) is kind
        if isinstance(result, AgentState):
            assert all(math.isfinite(v) for v in (*result.eta, *result.position_m))
            xx, xy, yy = result.covariance_m2
            assert xx > 0 and yy > 0 and xx * yy - xy * xy > 0


MSGPACK_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: (
        st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=10), children, max_size=6)
    ),
    max_leaves=20,
)


@FUZZ
@given(
    case=st.sampled_from(SAMPLES),
    field=st.text(max_size=20) | st.sampled_from(["eta", "seq", "covariance_m2", "neighbours"]),
    value=MSGPACK_VALUES,
)
def test_structurally_mutated_payloads_never_raise(
    case: tuple[KeyKind, str | None, Message], field: str, value: object
) -> None:
    kind, sender, msg = case
    obj = wire(msg)
    obj[field] = value
    result = decode(kind, pack(obj), sender)
    assert isinstance(result, Rejection | AgentState | RateCommand | ModeCommand | Telemetry)
