"""Load a `SwarmformConfig` from TOML, with errors that name the file and the field."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from swarmform.config.models import SwarmformConfig


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the file and the field."""


def _describe(error: ValidationError, source: str) -> str:
    lines = []
    for item in error.errors():
        location = ".".join(str(part) for part in item["loc"]) or "(top level)"
        lines.append(f"{source}: {location}: {item['msg']}")
    return "\n".join(lines)


def config_from_mapping(data: Mapping[str, Any], source: str = "<config>") -> SwarmformConfig:
    try:
        return SwarmformConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_describe(error, source)) from None


def load_config_text(text: str, source: str = "<string>") -> SwarmformConfig:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{source}: not valid TOML: {error}") from None
    return config_from_mapping(data, source)


def load_config(path: str | Path) -> SwarmformConfig:
    """Read and validate one TOML file (a swarm, or a scenario: the same schema)."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as error:
        raise ConfigError(f"{file}: cannot read: {error.strerror}") from None
    return load_config_text(text, str(file))
