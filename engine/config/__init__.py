"""Engine configuration: pydantic models, YAML presets in ``configs/``, dotted overrides."""

from .loader import ConfigError, config_hash, dump_config, load_config, parse_value
from .models import EngineConfig, RetargetConfig, SynthConfig, TwinConfig

__all__ = ["ConfigError", "EngineConfig", "RetargetConfig", "SynthConfig", "TwinConfig",
           "config_hash", "dump_config", "load_config", "parse_value"]
