"""Whatever the autopilot link says: well-formed MAVLink 2 frames from the vehicle's own system
with any field values (NaN, inf, float32 extremes, every integer of the field's type, any
bytes in text) never make the adapter raise, and what it reports stays usable: an estimate is
None or finite with a positive-definite covariance.

Driven on `InProcessAutopilot` (real MAVLink 2 packing and parsing in memory, manual clock):
the hostile frames are interleaved with the model's own traffic while the adapter flies.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from tests.mavlink_helpers import InProcessAutopilot

HANDLED = (
    "HEARTBEAT",
    "SYS_STATUS",
    "EKF_STATUS_REPORT",
    "GPS_RAW_INT",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "GLOBAL_POSITION_INT",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "STATUSTEXT",
    "COMMAND_ACK",
    "POSITION_TARGET_LOCAL_NED",
)
"""Every message type the adapter reads (`MavlinkVehicle._rx_*` and the HEARTBEAT)."""

_INTS = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _scalar(kind: str) -> st.SearchStrategy[Any]:
    if kind == "float":
        return st.floats(width=32)  # NaN and ±inf included
    if kind == "double":
        return st.floats()
    low, high = _INTS[kind]
    return st.one_of(st.sampled_from((low, high, 0, 1)), st.integers(low, high))


def _field(kind: str, length: int) -> st.SearchStrategy[Any]:
    if kind == "char":
        return st.binary(max_size=length)
    if length:
        return st.lists(_scalar(kind), min_size=length, max_size=length)
    return _scalar(kind)


def _message(name: str) -> st.SearchStrategy[Any]:
    cls = mavlink2.mavlink_map[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")]
    # pymavlink: fieldtypes follow the constructor's order, array_lengths the wire order
    length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    fields = [
        _field(kind, length[field])
        for field, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    ]
    return st.tuples(*fields).map(lambda values: cls(*values))


HOSTILE = st.one_of(*(_message(name) for name in HANDLED))


def _usable(ap: InProcessAutopilot) -> None:
    estimate = ap.vehicle.estimate()
    if estimate is None:
        return
    assert np.all(np.isfinite(estimate.position_m)) and np.isfinite(estimate.altitude_m)
    cov = estimate.covariance_m2
    assert cov.shape == (2, 2) and np.all(np.isfinite(cov)), cov
    assert np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() > 0.0, cov


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    autopilot=st.sampled_from(("px4", "ardupilot")),
    frames=st.lists(st.tuples(HOSTILE, st.integers(0, 3)), min_size=1, max_size=30),
)
def test_any_field_values_from_the_vehicle_leave_the_adapter_running_and_its_estimate_usable(
    autopilot: str, frames: list[tuple[Any, int]]
) -> None:
    ap = InProcessAutopilot(autopilot)
    ap.fly()
    goal = np.array([1.0, 0.5])
    received = ap.vehicle.counters()["received"]
    for msg, steps_after in frames:
        ap.link.deliver(msg)
        ap.vehicle.send_reference(goal, 5.0)
        for _ in range(1 + steps_after):
            ap.step()
            _usable(ap)
    counters = ap.vehicle.counters()
    assert counters["received"] > received  # the frames were parsed and handled
    ap.vehicle.status()  # still reportable
    ap.vehicle.warnings()
