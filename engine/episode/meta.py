"""``episode.json``: the episode's metadata model (schema 1.0)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (BaseModel, ConfigDict, Field, StrictInt, StrictStr, ValidationInfo,
                      field_validator)

SCHEMA_VERSION = "1.0"
HAND_SLOTS: tuple[str, str] = ("left", "right")  # slot index in hands.npz arrays
MESH_SUFFIXES = (".obj", ".stl")

_Strict = ConfigDict(extra="forbid", strict=True)


class ObjectSpec(BaseModel):
    """One object: ``mesh`` is a path relative to the episode folder (.obj or .stl,
    metres, object frame)."""

    model_config = _Strict
    mesh: StrictStr

    @field_validator("mesh")
    @classmethod
    def _suffix(cls, v: str) -> str:
        if not v.lower().endswith(MESH_SUFFIXES):
            raise ValueError(f"mesh must be a .obj or .stl file, got {v!r}")
        return v


class DepthSpec(BaseModel):
    """Per-frame depth PNGs ``<path>/000000.png``...: uint16, metres = value * scale_m."""

    model_config = _Strict
    path: StrictStr = "depth"
    format: Literal["png16"] = "png16"
    scale_m: float = Field(default=0.001, gt=0)


class StereoSpec(BaseModel):
    """Right camera of a rectified pair: same K and orientation as the left (rgb) camera,
    offset by +baseline_m along the left camera's x axis."""

    model_config = _Strict
    right: StrictStr = "stereo_right.mp4"
    baseline_m: float = Field(gt=0)


class EpisodeMeta(BaseModel):
    """Content of ``episode.json``. Unknown keys are rejected."""

    model_config = _Strict

    schema_version: Literal["1.0"]
    id: StrictStr = Field(min_length=1)
    source: StrictStr = Field(min_length=1)
    task: StrictStr = Field(min_length=1)
    fps: float = Field(gt=0)
    num_frames: StrictInt = Field(gt=0)
    hands: list[Literal["left", "right"]] = Field(min_length=1)
    units: Literal["m"]
    objects: dict[str, ObjectSpec] = Field(min_length=1)
    task_object: StrictStr
    prompt_point: list[float] | None = None
    rgb: StrictStr = "rgb.mp4"
    depth: DepthSpec | None = None
    stereo: StereoSpec | None = None
    extra: dict[str, Any] = Field(default_factory=dict)

    @field_validator("hands")
    @classmethod
    def _unique_hands(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError(f"duplicate hand in {v}")
        return sorted(v, key=HAND_SLOTS.index)

    @field_validator("prompt_point")
    @classmethod
    def _pp_len(cls, v: list[float] | None) -> list[float] | None:
        if v is not None:
            if len(v) != 2:
                raise ValueError(f"expected [u, v] pixel coordinates or null, got {v}")
            return [float(x) for x in v]
        return v

    @field_validator("task_object")
    @classmethod
    def _task_object_known(cls, v: str, info: ValidationInfo) -> str:
        objects = info.data.get("objects")
        if objects is not None and v not in objects:
            raise ValueError(f"{v!r} is not one of objects {sorted(objects)}")
        return v

    @property
    def hand_slots(self) -> list[int]:
        """Slot indices (0 = left, 1 = right) of the declared hands."""
        return [HAND_SLOTS.index(h) for h in self.hands]
