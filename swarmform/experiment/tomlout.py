"""A minimal TOML writer for the mappings this package round-trips (no tomli_w dependency).

Why it exists: the `processes` mode hands the launcher a scenario file and a netem profile
file built from mappings (a scaled agent list, an operator-link override), and the stdlib
only reads TOML. Top-level tables become `[name]` sections whose values are written inline
(inline tables, arrays of inline tables), which covers every structure of our configs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _key(key: str) -> str:
    bare = key and all(c.isalnum() or c in "_-" for c in key)
    return key if bare else json.dumps(key)


def _is_table_array(value: Any) -> bool:
    return (
        isinstance(value, list | tuple)
        and bool(value)
        and all(isinstance(v, Mapping) for v in value)
    )


def _section(path: str, table: Mapping[str, Any], array: bool) -> list[str]:
    """One `[path]` / `[[path]]` section: its inline values, then its arrays of tables."""
    lines = ["", f"[[{path}]]" if array else f"[{path}]"]
    lines += [f"{_key(k)} = {_value(v)}" for k, v in table.items() if not _is_table_array(v)]
    for k, v in table.items():
        if _is_table_array(v):
            for item in v:
                lines += _section(f"{path}.{_key(k)}", item, array=True)
    return lines


def dumps(data: Mapping[str, Any]) -> str:
    """TOML text for `data`; `tomllib.loads(dumps(d)) == d` for our config mappings.

    Arrays of tables one level deep become `[[a.b]]` sections (readable agent lists);
    anything deeper is written inline.
    """
    lines: list[str] = []
    for key, value in data.items():
        if not isinstance(value, Mapping) and not _is_table_array(value):
            lines.append(f"{_key(key)} = {_value(value)}")
    for key, value in data.items():
        if _is_table_array(value):
            for item in value:
                lines += _section(_key(key), item, array=True)
        elif isinstance(value, Mapping):
            lines += _section(_key(key), value, array=False)
    return "\n".join(lines).lstrip("\n") + "\n"
