"""Validated configuration: pydantic models loaded from TOML (unknown keys rejected)."""

from swarmform.config.loader import ConfigError, config_from_mapping, load_config, load_config_text
from swarmform.config.models import (
    AgentConfig,
    ControllerConfig,
    ObstacleConfig,
    RuntimeConfig,
    ScenarioConfig,
    SimConfig,
    SwarmConfig,
    SwarmformConfig,
)

__all__ = [
    "AgentConfig",
    "ConfigError",
    "ControllerConfig",
    "ObstacleConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "SimConfig",
    "SwarmConfig",
    "SwarmformConfig",
    "config_from_mapping",
    "load_config",
    "load_config_text",
]
