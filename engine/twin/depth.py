"""Metric depth for the twin: the episode's given depth, or stereo matching.

Every backend yields per-frame z-depth along the left (rgb) camera's optical axis,
float32 [H, W] metres, 0.0 = invalid — the convention of :meth:`Episode.depth`.

- :class:`GivenDepth`: the episode's ``depth/`` PNGs as-is.
- :class:`StereoSGBMDepth`: OpenCV semi-global block matching on the rectified pair
  (left = ``rgb.mp4``, right = ``stereo_right.mp4``), depth = f·B/d.
- :class:`FoundationStereoDepth`: slot for the learned stereo model (needs weights).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from engine.config.models import TwinConfig
from engine.episode import Episode

from .errors import BackendUnavailable, TwinError


@runtime_checkable
class DepthBackend(Protocol):
    """Produces metric depth for every frame of an episode."""

    name: str

    def frames(self, ep: Episode) -> Iterator[np.ndarray]:
        """Depth of frames 0..N-1 in order: float32 [H, W] metres, 0 = invalid."""
        ...


class GivenDepth:
    """The episode's own depth maps (sensor or renderer)."""

    name = "given"

    def frames(self, ep: Episode) -> Iterator[np.ndarray]:
        if not ep.has_depth:
            raise TwinError(f"{ep.root}: episode has no depth/ (episode.json 'depth' is null)")
        for i in range(ep.num_frames):
            yield ep.depth(i)


class StereoSGBMDepth:
    """OpenCV StereoSGBM on the rectified pair; depth z = fx · baseline / disparity.

    The disparity range covers depths from ``min_depth_m`` to infinity: numDisparities =
    ceil(fx·B/min_depth / 16)·16 (e.g. 80 px at 640×480, 74° hfov, B = 6 cm, 0.25 m).
    The matching cost uses ``block_size`` windows with the usual smoothness penalties
    P1 = 8·3·b², P2 = 32·3·b²; a uniqueness test, left-right check and speckle filter
    invalidate ambiguous pixels, then a ``median_px`` median filter on the (fixed-point)
    disparity removes isolated outliers (no WLS filter: it lives in opencv-contrib).
    Low-confidence pixels are then dropped: depth discontinuities (disparity range over
    5×5 above ``max_jump_px``), textureless pixels, and depth beyond ``max_depth_m``.
    Pixels without a valid disparity (occluded in the right view, textureless, the
    left border strip of width numDisparities) get depth 0.
    """

    name = "stereo_sgbm"

    def __init__(self, min_depth_m: float = 0.25, block_size: int = 5,
                 median_px: int = 5, max_depth_m: float = 3.0, max_jump_px: float = 1.0,
                 min_texture: float = 2.0) -> None:
        self.min_depth_m = float(min_depth_m)
        self.block_size = int(block_size) | 1
        self.median_px = int(median_px)
        self.max_depth_m = float(max_depth_m)
        self.max_jump_px = float(max_jump_px)
        self.min_texture = float(min_texture)

    def matcher(self, fx: float, baseline_m: float) -> cv2.StereoSGBM:
        """The SGBM matcher for focal length ``fx`` (px) and ``baseline_m`` (metres)."""
        num = int(math.ceil(fx * baseline_m / self.min_depth_m / 16.0)) * 16
        b = self.block_size
        return cv2.StereoSGBM.create(
            minDisparity=0, numDisparities=max(16, num), blockSize=b,
            P1=8 * 3 * b * b, P2=32 * 3 * b * b, disp12MaxDiff=1, uniquenessRatio=10,
            speckleWindowSize=100, speckleRange=2, preFilterCap=63,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)

    def compute(self, left_rgb: np.ndarray, right_rgb: np.ndarray, fx: float,
                baseline_m: float) -> np.ndarray:
        """Depth [H, W] float32 metres (0 = invalid) of one rectified RGB pair."""
        sgbm = self.matcher(fx, baseline_m)
        gl = cv2.cvtColor(left_rgb, cv2.COLOR_RGB2GRAY)
        gr = cv2.cvtColor(right_rgb, cv2.COLOR_RGB2GRAY)
        disp16 = sgbm.compute(gl, gr)  # int16, disparity * 16; < 0 invalid
        if self.median_px >= 3:
            k = self.median_px | 1
            invalid = disp16 <= 0
            med = cv2.medianBlur(np.where(invalid, 0, disp16).astype(np.uint16), min(k, 5))
            disp16 = np.where(invalid, 0, med.astype(np.int16))
        disp = disp16.astype(np.float32) / 16.0
        # confidence: drop depth discontinuities (foreground fattening at object edges:
        # disparity range in a 5x5 window > max_jump_px) and textureless pixels (mean
        # |dI/dx| over 7x7 below min_texture grey levels), where matching is ambiguous
        k = np.ones((5, 5), np.uint8)
        hi = cv2.dilate(disp, k)
        lo = cv2.erode(np.where(disp > 0, disp, np.float32(1e6)).astype(np.float32), k)
        tex = cv2.blur(np.abs(cv2.Sobel(gl.astype(np.float32), cv2.CV_32F, 1, 0, ksize=3)),
                       (7, 7))
        disp = np.where((hi - lo > self.max_jump_px) | (tex < self.min_texture), 0.0, disp)
        with np.errstate(divide="ignore"):
            depth = np.where(disp > 0.5, np.float32(fx * baseline_m) / disp, 0.0)
        depth[depth > self.max_depth_m] = 0.0
        return depth.astype(np.float32)

    def frames(self, ep: Episode) -> Iterator[np.ndarray]:
        right = ep.stereo_right_frames()
        if right is None or ep.stereo_baseline_m is None:
            raise TwinError(f"{ep.root}: episode has no stereo pair (episode.json 'stereo' "
                            "is null); cannot compute stereo depth")
        fx, B = ep.camera.fx, float(ep.stereo_baseline_m)
        for left, r in zip(ep.rgb_frames(), right):
            yield self.compute(left, r, fx, B)


class FoundationStereoDepth:
    """Slot for FoundationStereo (learned stereo matching; used by the paper).

    To plug it in: install the FoundationStereo code and torch with CUDA, download its
    checkpoint, and subclass this with ``compute(left_rgb, right_rgb, fx, baseline_m)``
    returning metric depth; pass ``checkpoint=`` the weights path. Nothing is downloaded
    here (no weights can be fetched at run time)."""

    name = "foundation_stereo"

    def __init__(self, checkpoint: str | None = None) -> None:
        self.checkpoint = checkpoint

    def frames(self, ep: Episode) -> Iterator[np.ndarray]:
        raise BackendUnavailable(
            "depth backend 'foundation_stereo' needs the FoundationStereo package "
            "(github.com/NVlabs/FoundationStereo), torch with CUDA and a checkpoint file; "
            "none is installed here — use twin.depth_source=stereo or given")


def depth_backend(ep: Episode, cfg: TwinConfig) -> DepthBackend:
    """The backend ``cfg.depth_source`` selects; ``auto`` = the given depth when the
    episode has it, else stereo SGBM."""
    src = cfg.depth_source
    if src == "auto":
        src = "given" if ep.has_depth else "stereo"
    if src == "given":
        return GivenDepth()
    if src == "stereo":
        return StereoSGBMDepth(cfg.stereo_min_depth_m, cfg.stereo_block_size,
                               cfg.stereo_median_px)
    return FoundationStereoDepth()


def estimate_depth(ep: Episode, cfg: TwinConfig) -> tuple[str, Iterator[np.ndarray]]:
    """(backend name, iterator of per-frame depth float32 [H, W] metres, 0 = invalid)."""
    b = depth_backend(ep, cfg)
    return b.name, b.frames(ep)
