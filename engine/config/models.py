"""Pydantic models of the engine configuration: one section per engine layer.

Units are in the field names (``_m`` metres, ``_deg`` degrees, ``_rad`` radians). Code works
in radians; a ``_deg`` field is converted once, by the property named ``..._rad``.
Unknown keys are rejected everywhere (``extra="forbid"``) so a typo never passes silently.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field,
                      StrictBool, StrictFloat, StrictInt)

#: Every config model rejects unknown keys. Fields use Strict types: no "1" -> 1 coercion.
SECTION_CONFIG = ConfigDict(extra="forbid")


def _even(v: int) -> int:
    """Reject odd values (video encoders need even frame sizes)."""
    if v % 2:
        raise ValueError(f"must be even, got {v}")
    return v


def _pair(v: Any) -> Any:
    """Accept a YAML list / tuple of exactly two items as ``(lo, hi)``."""
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"expected a list [lo, hi] of two numbers, got {v!r}")
    return tuple(v)


def _ordered(v: tuple[float, float]) -> tuple[float, float]:
    """Reject ``lo > hi``."""
    lo, hi = v
    if lo > hi:
        raise ValueError(f"range must satisfy lo <= hi, got [{lo}, {hi}]")
    return v


PositiveM = Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)]
#: A closed interval ``(lo, hi)`` of positive lengths in metres, sampled uniformly.
RangeM = Annotated[tuple[PositiveM, PositiveM], BeforeValidator(_pair), AfterValidator(_ordered)]
#: An even image dimension in pixels.
EvenPx = Annotated[StrictInt, Field(ge=32, le=4096), AfterValidator(_even)]


class SynthConfig(BaseModel):
    """The synthetic egocentric world: camera, simulation rate, randomisation, outputs."""

    model_config = SECTION_CONFIG

    width: EvenPx = 640
    height: EvenPx = 480
    hfov_deg: Annotated[StrictFloat, Field(ge=10, le=170)] = 74.0
    fps: Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)] = 30.0
    substeps: Annotated[StrictInt, Field(ge=1)] = 16
    stereo_baseline_m: PositiveM = 0.06
    keypoint_noise_m: Annotated[StrictFloat, Field(ge=0, allow_inf_nan=False)] = 0.005
    hand_length_range_m: RangeM = (0.17, 0.21)
    table_height_range_m: RangeM = (0.70, 0.76)
    eye_height_range_m: RangeM = (1.20, 1.30)
    write_depth: StrictBool = True
    write_stereo: StrictBool = True
    preview: StrictBool = True
    preview_frames: Annotated[StrictInt, Field(ge=1)] = 12
    preview_video_width: EvenPx = 480

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view in radians."""
        return math.radians(self.hfov_deg)


class EngineConfig(BaseModel):
    """The whole configuration: one field per section. Adding a section is one line here."""

    model_config = SECTION_CONFIG

    synth: SynthConfig = Field(default_factory=SynthConfig)
