"""The vehicle config (one TOML file into typed structs)."""

from edge.config.load import ConfigError, from_dict, load_config, shipped_config_path, to_dict, to_toml
from edge.config.schema import (
    BusConfig,
    CameraConfig,
    CanConfig,
    Config,
    Extrinsic,
    GnssConfig,
    Intrinsics,
    LidarConfig,
)
from edge.config.semantics import process_names
from edge.config.validate import Problem

__all__ = [
    "BusConfig",
    "CameraConfig",
    "CanConfig",
    "Config",
    "ConfigError",
    "Extrinsic",
    "GnssConfig",
    "Intrinsics",
    "LidarConfig",
    "Problem",
    "from_dict",
    "load_config",
    "process_names",
    "shipped_config_path",
    "to_dict",
    "to_toml",
]
