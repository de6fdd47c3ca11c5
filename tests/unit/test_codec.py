"""Codec: round trips, every rejection reason, and fuzzing (decode never raises). Bytes only."""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

import jsonschema
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmform.transport import keys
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
from swarmform.transport.schema import SCHEMAS, schema_of
from swarmform.transport.wire import wire_fields
from tests.builders import agent_state, telemetry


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
    }
    return agent_state(**{**fields, **overrides})


def make_telemetry() -> Telemetry:
    return telemetry(
        "a2",
        3,
        sent_time_s=100.0,
        mode="hold",
        armed=True,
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
    (KeyKind.TELEMETRY, "a2", telemetry("a2", seq=0)),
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


# ---------------------------------------------------------------------- schema tables

# Wire bytes pinned: RateCommand is byte for byte what the codec sent before the schema
# tables; AgentState is that map with `position_valid` appended, ModeCommand with
# `assignment`, Telemetry with the safety fields (holding ... morph_progress).
GOLDEN_HEX = {
    "rate": (
        "87a46b696e64a472617465a6736368656d6101a973656e6465725f6964a86f70657261746f72a373"
        "657100ab73656e745f74696d655f73cb3ff0000000000000a86574615f7261746595cb0000000000"
        "000000cb0000000000000000cb0000000000000000cb3fe0000000000000cb0000000000000000a7"
        "646561646d616ec3"
    ),
    "mode": (
        "89a46b696e64a46d6f6465a6736368656d6101a973656e6465725f6964a86f70657261746f72a373"
        "657104ab73656e745f74696d655f73cb4000000000000000a7636f6d6d616e64a57368617065a573"
        "68617065a6636972636c65b06566666563746976655f74696d655f73cb400c000000000000aa6173"
        "7369676e6d656e74c0"
    ),
    "state": (
        "de0013a46b696e64a57374617465a6736368656d6101a973656e6465725f6964a26131a373657107"
        "ab73656e745f74696d655f73cb4029000000000000a365746195cb3fb999999999999acb3ff00000"
        "00000000cb3ff8000000000000cbc008000000000000cb4011000000000000aa706f736974696f6e"
        "5f6d92cbc000000000000000cb400c000000000000ad636f76617269616e63655f6d3293cb3fa47a"
        "e147ae147bcb3f847ae147ae147bcb3fb70a3d70a3d70aa87261646975735f6dcb3fd33333333333"
        "33a46d6f6465a6666c79696e67a76865616c746879c3a8616972626f726e65c3ab7265666572656e"
        "63655f6d92cb0000000000000000cb0000000000000000a86574615f7261746595cb000000000000"
        "0000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000af74"
        "7275655f706f736974696f6e5f6dc0ab7469636b5f74696d655f73c0b070726f6a656374696f6e5f"
        "6163746564c2aa696e6665617369626c65c2ae706f736974696f6e5f76616c6964c3"
    ),
    "telemetry": (
        "de0026a46b696e64a974656c656d65747279a6736368656d6101a973656e6465725f6964a26132a3"
        "73657100ab73656e745f74696d655f73cb0000000000000000a46d6f6465a469646c65a561726d65"
        "64c2a8616972626f726e65c2a47469636b00ac6d69737365645f7469636b7300b17469636b5f6a69"
        "747465725f7039395f73cb0000000000000000aa6e65696768626f75727380a56c696e6b7380ac6d"
        "696e5f6d617267696e5f6dc0b1636f6e73747261696e745f616374697665c2aa696e666561736962"
        "6c65c2b070726f6a656374696f6e5f6163746564c2ad73706565645f6c696d69746564c2b36c6173"
        "745f6d6f64655f7365715f61636b6564c0b16f70657261746f725f6661696c73616665c2a8776172"
        "6e696e677390a872656a656374656480a7686f6c64696e67c2b1696e6665617369626c655f726561"
        "736f6ec0b0696e6665617369626c655f706169727390ab67756172645f616374656400aa67756172"
        "645f68656c6400b067756172645f6e65696768626f75727390aa686f6c645f7469636b7300ad7368"
        "6170655f7265667573656400ae6d6f7270685f70726f6772657373c0aa616c7469747564655f6dc0"
        "af6d6f64655f736571735f61636b656490b26e65696768626f75725f72656a656374656480a66661756c747300"
        "a874616b656f766572c0a974616b656f7665727300ad6c6174655f636f6d6d616e647300"
    ),
}
MODE_BEFORE_ASSIGNMENT_HEX = (
    "88a46b696e64a46d6f6465a6736368656d6101a973656e6465725f6964a86f70657261746f72a373"
    "657104ab73656e745f74696d655f73cb4000000000000000a7636f6d6d616e64a57368617065a573"
    "68617065a6636972636c65b06566666563746976655f74696d655f73cb400c000000000000"
)
TELEMETRY_BEFORE_SAFETY_HEX = (
    "de0016a46b696e64a974656c656d65747279a6736368656d6101a973656e6465725f6964a26132a3"
    "73657100ab73656e745f74696d655f73cb0000000000000000a46d6f6465a469646c65a561726d65"
    "64c2a8616972626f726e65c2a47469636b00ac6d69737365645f7469636b7300b17469636b5f6a69"
    "747465725f7039395f73cb0000000000000000aa6e65696768626f75727380a56c696e6b7380ac6d"
    "696e5f6d617267696e5f6dc0b1636f6e73747261696e745f616374697665c2aa696e666561736962"
    "6c65c2b070726f6a656374696f6e5f6163746564c2ad73706565645f6c696d69746564c2b36c6173"
    "745f6d6f64655f7365715f61636b6564c0b16f70657261746f725f6661696c73616665c2a8776172"
    "6e696e677390a872656a656374656480"
)
STATE_BEFORE_POSITION_VALID_HEX = (
    "de0012a46b696e64a57374617465a6736368656d6101a973656e6465725f6964a26131a373657107"
    "ab73656e745f74696d655f73cb4029000000000000a365746195cb3fb999999999999acb3ff00000"
    "00000000cb3ff8000000000000cbc008000000000000cb4011000000000000aa706f736974696f6e"
    "5f6d92cbc000000000000000cb400c000000000000ad636f76617269616e63655f6d3293cb3fa47a"
    "e147ae147bcb3f847ae147ae147bcb3fb70a3d70a3d70aa87261646975735f6dcb3fd33333333333"
    "33a46d6f6465a6666c79696e67a76865616c746879c3a8616972626f726e65c3ab7265666572656e"
    "63655f6d92cb0000000000000000cb0000000000000000a86574615f7261746595cb000000000000"
    "0000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000af74"
    "7275655f706f736974696f6e5f6dc0ab7469636b5f74696d655f73c0b070726f6a656374696f6e5f"
    "6163746564c2aa696e6665617369626c65c2"
)


def golden_messages() -> dict[str, Message]:
    return {
        "rate": SAMPLES[1][2],
        "mode": SAMPLES[2][2],
        "state": make_state(),
        "telemetry": SAMPLES[5][2],
    }


@pytest.mark.parametrize("name", sorted(GOLDEN_HEX))
def test_wire_bytes_are_pinned(name: str) -> None:
    assert encode(golden_messages()[name]).hex() == GOLDEN_HEX[name]


def test_position_valid_is_appended_to_the_previous_state_layout() -> None:
    before = msgpack.unpackb(bytes.fromhex(STATE_BEFORE_POSITION_VALID_HEX), raw=False)
    assert list(wire(make_state())) == [*before, "position_valid"]
    assert pack({**before, "position_valid": True}) == encode(make_state())


def test_position_valid_round_trips_and_is_checked() -> None:
    placeholder = make_state(position_valid=False)
    assert decode(KeyKind.STATE, encode(placeholder), "a1") == placeholder
    assert make_state().position_valid is True  # the default: a real estimate
    assert reason_of(KeyKind.STATE, mutated(placeholder, position_valid=0)) is (
        RejectReason.WRONG_TYPE
    )
    assert reason_of(KeyKind.STATE, mutated(placeholder, position_valid=_DELETE)) is (
        RejectReason.MISSING_FIELD
    )


@pytest.mark.parametrize("kind", list(SCHEMAS))
def test_each_table_covers_its_dataclass_exactly(kind: KeyKind) -> None:
    schema = SCHEMAS[kind]
    fields = {f.name for f in dataclasses.fields(schema.cls)}
    assert set(schema.field_names) == fields
    assert schema.field_names[:4] == ("schema", "sender_id", "seq", "sent_time_s")
    json_schema = schema.json_schema()
    assert set(json_schema["properties"]) == {"kind", *fields}
    assert json_schema["required"] == sorted({"kind", *fields})
    sample = next(m for k, _, m in SAMPLES if k is kind)
    assert list(wire(sample)) == ["kind", *schema.field_names]
    jsonschema.Draft202012Validator(json_schema).validate(wire(sample))


def test_a_field_without_a_wire_type_is_refused_at_import() -> None:
    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Untyped:
        count: int

    with pytest.raises(TypeError, match=r"Untyped\.count"):
        wire_fields(Untyped)


def test_the_tables_drive_keys_and_qos() -> None:
    assert SCHEMAS[KeyKind.STATE].key("s", "a1") == keys.state_key("s", "a1")
    assert SCHEMAS[KeyKind.TELEMETRY].key("s", "a1") == keys.telemetry_key("s", "a1")
    assert SCHEMAS[KeyKind.RATE].key("s", "a1") == keys.rate_key("s")
    assert SCHEMAS[KeyKind.MODE].key("s", "a1") == keys.mode_key("s")
    assert SCHEMAS[KeyKind.MODE].qos.reliable and SCHEMAS[KeyKind.MODE].qos.block_when_congested
    assert not any(SCHEMAS[k].qos.reliable for k in (KeyKind.STATE, KeyKind.RATE))
    with pytest.raises(TypeError):
        schema_of(object())  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "before", "added"),
    # telemetry: 9 safety fields, altitude_m, then acked seqs, neighbour rejections, faults,
    # takeover, takeovers, late_commands
    [("mode", MODE_BEFORE_ASSIGNMENT_HEX, 1), ("telemetry", TELEMETRY_BEFORE_SAFETY_HEX, 16)],
)
def test_new_fields_are_appended_to_the_previous_layout(name: str, before: str, added: int) -> None:
    """The morph and safety fields only append entries: the previous bytes are a prefix of
    the new map body (so a recording's older layout stays readable by eye and by diff)."""
    now = encode(golden_messages()[name]).hex()
    # fixmap (0x8N) or map16 (0xde NNNN) header, then the same entries in the same order
    def body(h: str) -> tuple[int, str]:
        if h.startswith("de"):
            return int(h[2:6], 16), h[6:]
        return int(h[:2], 16) - 0x80, h[2:]
    count_before, body_before = body(before)
    count_now, body_now = body(now)
    assert count_now == count_before + added
    assert body_now.startswith(body_before)


# --------------------------------------------------------------- the fast AgentState path

SUBTLE = st.sampled_from(
    [
        *(0.0, -0.0, -1.0, 1e308, -1e308, 5e-324, math.nan, math.inf, -math.inf),
        *(1, 0, -1, 2**64 - 1, -(2**63), True, False, None, "a1"),
    ]
)
"""Values one check away from valid (an int or a bool for a float, NaN, 0 for a positive)."""
NASTY_VALUES = st.one_of(
    SUBTLE,
    SUBTLE,
    SUBTLE,
    st.floats(allow_nan=True, allow_infinity=True),
    st.none(),
    st.sampled_from(["", "a1", "a 1", "flying", "x" * 65]),
    st.lists(st.one_of(st.floats(), st.integers(-3, 3), st.booleans(), st.none()), max_size=6),
    st.dictionaries(st.text(max_size=3), st.integers(-3, 3), max_size=2),
)
STATE_FIELDS = [n for n in SCHEMAS[KeyKind.STATE].field_names if n != "schema"]


@st.composite
def state_maps(draw: st.DrawFn) -> dict[object, object]:
    """A valid state's wire map (random values), then up to 3 field mutations."""
    vector = lambda n: st.tuples(*[st.floats(-1e3, 1e3)] * n)  # noqa: E731
    var = st.floats(1e-3, 10.0)
    state = make_state(
        seq=draw(st.integers(0, 2**64 - 1)),
        sent_time_s=draw(st.floats(-1e6, 1e6)),
        eta=draw(vector(5)),
        position_m=draw(vector(2)),
        covariance_m2=(draw(var), draw(st.floats(-1e-3, 1e-3)), draw(var)),
        radius_m=draw(st.floats(1e-3, 10.0)),
        eta_rate=draw(vector(5)),
        true_position_m=draw(st.none() | vector(2)),
        tick_time_s=draw(st.none() | st.floats(-1e6, 1e6)),
        position_valid=draw(st.booleans()),
    )
    obj: dict[object, object] = msgpack.unpackb(encode(state), raw=False)
    for _ in range(draw(st.integers(0, 3))):
        action = draw(st.sampled_from(["replace", "replace", "item", "delete", "extra"]))
        name = draw(st.sampled_from(STATE_FIELDS))
        if action == "replace":
            obj[name] = draw(NASTY_VALUES)
        elif action == "item" and isinstance(obj.get(name), list) and obj[name]:
            items = list(obj[name])  # type: ignore[call-overload]
            items[draw(st.integers(0, len(items) - 1))] = draw(NASTY_VALUES)
            obj[name] = items
        elif action == "delete":
            obj.pop(name, None)
        elif action == "extra":
            obj[draw(st.sampled_from(["extra", 7, "Kind"]))] = 1.0
    if draw(st.booleans()) and draw(st.booleans()):
        obj["schema"] = draw(st.sampled_from([1.0, True, 2, SCHEMA_VERSION]))
    return obj


def _both_paths(obj: dict[object, object], sender: str) -> tuple[object, object]:
    """`decode` of `obj` with the fast path, and with the strict path alone."""
    from unittest import mock

    from swarmform.transport import codec

    payload = msgpack.packb(obj, use_bin_type=True)
    fast = decode(KeyKind.STATE, payload, sender)
    with mock.patch.object(codec, "_fast_state", lambda _obj: None):
        strict = decode(KeyKind.STATE, payload, sender)
    return _typed(fast), _typed(strict)


def _typed(msg: Message | Rejection) -> object:
    """Value and type of every field (1 == 1.0 == True, but they are not the same decode)."""
    if isinstance(msg, Rejection):
        return msg.reason
    return [(f.name, repr(getattr(msg, f.name))) for f in dataclasses.fields(msg)]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(state_maps(), st.sampled_from(["a1", "a2"]))
def test_the_fast_state_path_and_the_strict_path_agree(
    obj: dict[object, object], sender: str
) -> None:
    """Issue 12 item 3: the same message or the same rejection reason, on valid and invalid
    maps; whatever the fast path accepts the strict path accepts with identical values."""
    from swarmform.transport import codec

    fast, strict = _both_paths(obj, sender)
    assert fast == strict
    accepted = codec._fast_state(dict(obj))
    if accepted is not None:
        body = {k: v for k, v in obj.items() if k != "kind"}
        assert _typed(accepted) == _typed(SCHEMAS[KeyKind.STATE].from_wire(body))


def test_our_own_states_take_the_fast_path() -> None:
    """Otherwise the comparison above would compare the strict path with itself."""
    from swarmform.transport import codec

    for state in (make_state(), make_state(true_position_m=(1.0, 2.0), tick_time_s=3.0)):
        obj = msgpack.unpackb(encode(state), raw=False)
        assert codec._fast_state(obj) == state


def test_every_single_subtle_mutation_gets_the_same_answer_on_both_paths() -> None:
    """Each field, and each item of each vector, replaced by each value one check away from
    valid (and each field left out): the fast path may not accept what the strict one refuses."""
    base: dict[object, object] = msgpack.unpackb(
        encode(make_state(true_position_m=(1.0, 2.0), tick_time_s=3.0)), raw=False
    )
    values = list(SUBTLE.elements)  # type: ignore[attr-defined]
    cases: list[dict[object, object]] = []
    for name in STATE_FIELDS:
        cases.append({k: v for k, v in base.items() if k != name})
        for value in values:
            cases.append({**base, name: value})
            item = base[name]
            if isinstance(item, list):
                for i in range(len(item)):
                    changed = [value if j == i else x for j, x in enumerate(item)]
                    cases.append({**base, name: changed})
    cases += [{**base, "schema": value} for value in (1.0, True, SCHEMA_VERSION + 1)]
    rejected = 0
    for obj in cases:
        fast, strict = _both_paths(obj, "a1")
        assert fast == strict, obj
        rejected += isinstance(strict, RejectReason)
    assert 0 < rejected < len(cases)
