"""The exports' one video writer: RGB frames -> an H.264 (libx264) yuv420p MP4 through PyAV.

The encoder is the project's one H.264 writer (:class:`engine.episode.H264Writer`, PyAV's
bundled libx264; OpenCV's wheels cannot encode H.264, and LeRobot and browsers want H.264
or AV1 with yuv420p); this module holds the exports' settings. Frame ``i`` of the file has
the presentation time ``i / fps`` exactly (time base ``1 / fps``, no B-frames), which
LeRobot's timestamp-based decoding relies on. Odd sizes are padded to even by repeating the
last row / column (yuv420p needs even).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction

from engine.episode.video import H264Writer as _H264Writer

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


class H264Writer(_H264Writer):
    """Append RGB uint8 frames [height, width, 3] (blocks [n, height, width, 3]) to an H.264
    MP4 at ``fps``: the project's one H.264 encoder (:class:`engine.episode.H264Writer`)
    with the export's :class:`VideoOptions`, no B-frames, odd sizes padded to even, OpenCV's
    faster RGB -> I420 (the export's speed target), the index at the end (no ``+faststart``: nothing streams an export). ``num_frames`` counts
    what was written. Note the (height, width) argument order of the exports."""

    def __init__(self, path: str | os.PathLike[str], fps: float, height: int, width: int,
                 options: VideoOptions | None = None) -> None:
        self.options = options or VideoOptions()
        super().__init__(path, fps, width, height, crf=int(self.options.crf),
                         preset=self.options.preset, gop=int(self.options.gop), bframes=0,
                         faststart=False, pad_odd=True, fast_yuv=True)
