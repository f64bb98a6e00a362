"""The exports' one video writer: RGB frames -> an H.264 (libx264) yuv420p MP4 through PyAV.

Why not :class:`engine.episode.video.VideoWriter`: it writes mp4v through OpenCV, whose
wheels cannot encode H.264; LeRobot (and browsers) want H.264 or AV1 with yuv420p. PyAV's
wheels bundle libx264. Frame ``i`` of the file has the presentation time ``i / fps`` exactly
(time base ``1 / fps``, no B-frames), which LeRobot's timestamp-based decoding relies on.
Odd sizes are padded to even by repeating the last row / column (yuv420p needs even).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType

import numpy as np

__all__ = ["PRESETS", "H264Writer", "VideoOptions", "even_size", "fps_fraction"]

#: x264's speed presets, fastest first.
PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
           "slower", "veryslow")


@dataclass(frozen=True)
class VideoOptions:
    """Encoder settings: ``crf`` (x264 constant rate factor, 0 lossless .. 51; 18 is
    visually near-lossless), ``preset`` (x264 speed preset: ``ultrafast`` by default, which
    keeps an export within 2x the time to read the store; ``veryfast`` or slower give files
    about half the size for 1.5-2x the encoding time), ``gop`` (frames between keyframes;
    LeRobot records with 2 so that random access decodes at most one extra frame)."""

    crf: int = 18
    preset: str = "ultrafast"
    gop: int = 2

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset: {self.preset!r} is not one of {', '.join(PRESETS)}")
        if not 0 <= int(self.crf) <= 51:
            raise ValueError(f"crf: must be 0..51, got {self.crf}")
        if int(self.gop) < 1:
            raise ValueError(f"gop: must be >= 1, got {self.gop}")

    def to_dict(self) -> dict[str, object]:
        return {"codec": "h264", "pix_fmt": "yuv420p", "crf": self.crf,
                "preset": self.preset, "gop": self.gop}


def even_size(height: int, width: int) -> tuple[int, int]:
    """(height, width) rounded up to even numbers (the encoded video's size)."""
    return height + height % 2, width + width % 2


def fps_fraction(fps: float) -> Fraction:
    """``fps`` as an exact fraction (29.97 -> 2997/100; at most 1001 in the denominator)."""
    return Fraction(fps).limit_denominator(1001)


class H264Writer:
    """Append RGB uint8 frames [height, width, 3] (blocks [n, height, width, 3]) to an H.264
    MP4 at ``fps``. ``num_frames`` counts what was written."""

    def __init__(self, path: str | os.PathLike[str], fps: float, height: int, width: int,
                 options: VideoOptions | None = None) -> None:
        import av

        self.path = Path(path)
        self.height, self.width = int(height), int(width)
        self.options = options or VideoOptions()
        self.num_frames = 0
        out_h, out_w = even_size(self.height, self.width)
        rate = fps_fraction(fps)
        self._container = av.open(str(self.path), mode="w", format="mp4")
        try:
            stream = self._container.add_stream("libx264", rate=rate)
            stream.width, stream.height, stream.pix_fmt = out_w, out_h, "yuv420p"
            stream.time_base = 1 / rate
            stream.codec_context.gop_size = int(self.options.gop)
            stream.codec_context.max_b_frames = 0
            stream.options = {"crf": str(int(self.options.crf)), "preset": self.options.preset,
                              "bf": "0", "keyint_min": str(int(self.options.gop))}
        except BaseException:
            self._container.close()
            raise
        self._stream = stream
        self._pad = (out_h - self.height, out_w - self.width)

    def write(self, frames: np.ndarray | Iterable[np.ndarray]) -> None:
        """Append one frame [H,W,3] or a block [n,H,W,3] (uint8 RGB)."""
        import av
        import cv2

        a = np.asarray(frames) if isinstance(frames, np.ndarray) else np.stack(list(frames))
        block = a[None] if a.ndim == 3 else a
        if block.dtype != np.uint8 or block.shape[1:] != (self.height, self.width, 3):
            raise ValueError(f"{self.path}: frames must be uint8 [n,{self.height},"
                             f"{self.width},3], got {block.dtype} {list(block.shape)}")
        if any(self._pad):
            block = np.pad(block, ((0, 0), (0, self._pad[0]), (0, self._pad[1]), (0, 0)),
                           mode="edge")
        for rgb in block:
            # OpenCV's RGB -> I420 (BT.601, video range: what libswscale would do, at about
            # half its cost)
            yuv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV_I420)
            frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
            frame.pts = self.num_frames
            self._container.mux(self._stream.encode(frame))
            self.num_frames += 1

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        if self._container is not None:
            try:
                self._container.mux(self._stream.encode(None))
            finally:
                self._container.close()
                self._container = None

    def __enter__(self) -> H264Writer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
