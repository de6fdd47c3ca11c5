"""JSON Schemas (draft 2020-12) of the four message kinds, as recorded in MCAP.

They describe the codec's wire map (field for field the message dataclass, plus `kind`), so
Foxglove can decode and plot the JSON messages; the tests validate every recorded message
against them. Why derived from the dataclasses' type hints rather than written out: the
message types evolve (TRANSPORT owns them); a hand-written copy would silently drift, a
derived one cannot.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

from swarmform.transport.keys import KeyKind
from swarmform.transport.messages import AgentState, ModeCommand, RateCommand, Telemetry

DESCRIPTIONS: dict[str, str] = {
    "sent_time_s": "sender's monotonic clock (s)",
    "eta": "(phi_rad, s_x, s_y, t_x_m, t_y_m)",
    "eta_rate": "rate of eta, per second",
    "position_m": "position estimate mean, ENU (m)",
    "covariance_m2": "(xx, xy, yy) of the position covariance (m^2)",
    "reference_m": "position reference sent to the vehicle (m)",
    "true_position_m": "simulated ground truth (m)",
    "links": "src id -> netem link counters",
    "neighbours": "neighbour id -> how this agent sees it",
}

_NESTED: dict[str, dict[str, Any]] = {
    # Telemetry's maps: their value types are dataclasses / mappings of numbers.
    "neighbours": {
        "type": "object",
        "additionalProperties": {
            "type": "object",
            "properties": {
                "alive": {"type": "boolean"},
                "age_s": {"type": "number"},
                "stale": {"type": "boolean"},
            },
            "required": ["age_s", "alive", "stale"],
        },
    },
    "links": {
        "type": "object",
        "additionalProperties": {"type": "object", "additionalProperties": {"type": "number"}},
    },
}


def _schema_of(hint: Any) -> dict[str, Any]:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        options = [_schema_of(a) for a in args if a is not type(None)]
        nullable = type(None) in args
        out = options[0] if len(options) == 1 else {"anyOf": options}
        return {"anyOf": [out, {"type": "null"}]} if nullable else out
    if origin is typing.Literal:
        return {"type": "string", "enum": list(args)}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _schema_of(args[0])}
        return {
            "type": "array",
            "items": _schema_of(args[0]),
            "minItems": len(args),
            "maxItems": len(args),
        }
    if origin is not None and isinstance(origin, type) and issubclass(origin, Mapping):
        return {"type": "object", "additionalProperties": _schema_of(args[1])}
    if hint is bool:
        return {"type": "boolean"}
    if hint is int:
        return {"type": "integer"}
    if hint is float:
        return {"type": "number"}
    if hint is str:
        return {"type": "string"}
    return {}


def message_schema(cls: type, title: str) -> dict[str, Any]:
    """The JSON Schema of `cls`'s wire map."""
    hints = typing.get_type_hints(cls)
    properties: dict[str, Any] = {"kind": {"type": "string"}}
    for f in dataclasses.fields(cls):
        prop = _NESTED.get(f.name) or _schema_of(hints[f.name])
        if f.name in DESCRIPTIONS:
            prop = {**prop, "description": DESCRIPTIONS[f.name]}
        properties[f.name] = prop
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": sorted(properties),
        "additionalProperties": False,
    }


SCHEMAS: dict[KeyKind, tuple[str, dict[str, Any]]] = {
    kind: (f"swarmform.{cls.__name__}", message_schema(cls, f"swarmform.{cls.__name__}"))
    for kind, cls in (
        (KeyKind.STATE, AgentState),
        (KeyKind.TELEMETRY, Telemetry),
        (KeyKind.RATE, RateCommand),
        (KeyKind.MODE, ModeCommand),
    )
}
