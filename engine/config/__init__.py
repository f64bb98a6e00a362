"""Engine configuration: pydantic models, YAML presets in ``configs/``, dotted overrides."""

from .loader import ConfigError, config_hash, dump_config, load_config, load_model, parse_value
from .models import (DomainRandConfig, EngineConfig, MPCConfig, ObjectiveConfig, RLConfig,
                     RetargetConfig, RobotConfig, SimConfig, SolveConfig, SynthConfig, TwinConfig,
                     StoreConfig, VisualConfig)

__all__ = ["ConfigError", "DomainRandConfig", "EngineConfig", "MPCConfig", "ObjectiveConfig", "RLConfig",
           "RetargetConfig", "RobotConfig", "SimConfig", "SolveConfig", "StoreConfig", "SynthConfig", "TwinConfig", "VisualConfig",
           "config_hash", "dump_config", "load_config", "load_model", "parse_value"]
