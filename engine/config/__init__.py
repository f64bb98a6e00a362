"""Engine configuration: pydantic models, YAML presets in ``configs/``, dotted overrides."""

from .loader import ConfigError, config_hash, dump_config, load_config, parse_value
from .models import EngineConfig, SynthConfig

__all__ = ["ConfigError", "EngineConfig", "SynthConfig", "config_hash", "dump_config",
           "load_config", "parse_value"]
