"""Pinhole intrinsics of the episode camera (``camera.json``).

Camera frame is OpenCV's: x right, y down, z forward (optical axis); pixels (u, v) with
(0, 0) at the centre of the top-left pixel (OpenCV's convention); K in pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt


class CameraFile(BaseModel):
    """Schema of ``camera.json``."""

    model_config = ConfigDict(extra="forbid")

    model: Literal["pinhole"]
    convention: Literal["opencv"]
    width: StrictInt = Field(gt=0)
    height: StrictInt = Field(gt=0)
    K: list[list[float]]


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """Undistorted pinhole camera: image ``width`` x ``height`` pixels, ``K`` 3x3 float64."""

    width: int
    height: int
    K: np.ndarray

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"K: expected a finite 3x3 matrix, got shape {list(K.shape)}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K: focal lengths must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
        if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
            raise ValueError("K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be > 0, got {self.width}x{self.height}")
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_deg: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre ((W − 1)/2, (H − 1)/2 with
        pixel centres at integers), vertical field of view in degrees (as MuJoCo cameras
        define it)."""
        f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(width, height, np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2],
                                            [0, 0, 1]]))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Points ``[..., 3]`` in the camera frame (metres) → pixels ``[..., 2]`` (u, v).
        Points with z <= 0 give NaN."""
        p = np.asarray(points_cam, dtype=np.float64)
        if p.shape[-1] != 3:
            raise ValueError(f"points_cam: expected shape [..., 3], got {list(p.shape)}")
        uvw = p @ self.K.T
        z = uvw[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = uvw[..., :2] / z
        return np.where(z > 0, uv, np.nan)

    def unproject(self, uv: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """Pixels ``[..., 2]`` with z-depth (metres, along the optical axis) → points
        ``[..., 3]`` in the camera frame."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        ones = np.ones(uv.shape[:-1] + (1,))
        rays = np.concatenate([uv, ones], axis=-1) @ np.linalg.inv(self.K).T
        return rays * z[..., None]

    def to_json_dict(self) -> dict[str, Any]:
        """Content of ``camera.json``."""
        return {"model": "pinhole", "convention": "opencv", "width": self.width,
                "height": self.height, "K": self.K.tolist()}

    @classmethod
    def from_json_dict(cls, data: dict[str, Any]) -> CameraIntrinsics:
        """Parse ``camera.json`` content (raises pydantic ValidationError / ValueError)."""
        f = CameraFile.model_validate(data)
        return cls(f.width, f.height, np.array(f.K, dtype=np.float64))
