"""MP4 video helpers. Public frames are RGB uint8 [H, W, 3]; OpenCV's BGR stays inside.

Two writers: :class:`VideoWriter` (OpenCV: the episode format's own ``rgb.mp4`` in mp4v and
the lossless FFV1 stereo view) and :class:`H264Writer` (PyAV: H.264 yuv420p MP4, which
browsers play; OpenCV's wheel has no H.264 encoder and browsers do not play mp4v) — as
:class:`PreviewWriter` every preview a person looks at (report, Prefect artifacts,
evaluation videos), and the exports' videos (``engine.export.video``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np

from .errors import EpisodeError

FOURCC = "mp4v"
#: Lossless codec for streams a matcher reads pixel-exactly (FFV1 in Matroska, RGB kept
#: exactly through OpenCV's FFmpeg backend): ``VideoWriter(..., fourcc=LOSSLESS_FOURCC)``.
LOSSLESS_FOURCC = "FFV1"


#: The preview codec (PyAV / FFmpeg encoder name), pixel format and constant rate factor.
PREVIEW_CODEC = "libx264"
PREVIEW_PIX_FMT = "yuv420p"
PREVIEW_CRF = 20


class VideoWriter:
    """Write RGB uint8 frames [height, width, 3] to a video at ``fps``: an MP4 with codec
    mp4v (lossy, default) or, with ``fourcc="FFV1"``, a lossless FFV1 stream (use a
    ``.mkv`` path). Width and height must be even (mp4v would silently crop)."""

    def __init__(self, path: str | Path, fps: float, width: int, height: int,
                 fourcc: str = FOURCC) -> None:
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self.num_frames = 0
        self._w = None
        if self.width % 2 or self.height % 2 or self.width <= 0 or self.height <= 0:
            # mp4v silently crops odd sizes to even ones.
            raise ValueError(f"{self.path}: video width and height must be even and > 0, got "
                             f"{self.width}x{self.height} (crop the images and adjust K)")
        self._w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*fourcc), float(fps),
                                  (self.width, self.height))
        if not self._w.isOpened():
            raise EpisodeError(f"{self.path}: cannot open video for writing")

    def write(self, rgb: np.ndarray, name: str = "rgb") -> None:
        """Append one frame; ``name`` is used in the error message for a bad frame."""
        if self._w is None:
            raise EpisodeError(f"{self.path}: video writer is closed")
        check_rgb(rgb, self.height, self.width, name)
        self._w.write(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        self.num_frames += 1

    def close(self) -> None:
        if self._w is not None:
            self._w.release()
            self._w = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class H264Writer:
    """Write RGB uint8 frames [height, width, 3] (or blocks [n, height, width, 3]) at
    ``fps`` to an H.264 (libx264, PyAV's bundled FFmpeg) yuv420p MP4 — the project's one
    H.264 encoder, for the previews (:class:`PreviewWriter`) and the exports' videos
    (``engine.export.video``). Frame i has the presentation time i / fps exactly (time base
    1 / fps). ``crf`` (0 lossless .. 51), ``preset`` (x264's speed preset), ``gop`` (frames
    between keyframes; None: x264's default), ``bframes`` (None: x264's default),
    ``faststart`` (the index first, so a ``<video>`` starts before the whole file is read),
    ``pad_odd`` (odd sizes padded to even by repeating the last row / column, since yuv420p
    halves the chroma planes; else odd sizes are refused), ``fast_yuv`` (RGB -> I420 by
    OpenCV, BT.601 video range, at about half libswscale's cost but with a plainer chroma
    filter: about 2 dB less PSNR on sharp colour edges; else FFmpeg's libswscale). I/O and
    encoder errors are one :class:`EpisodeError` naming the file."""

    _what = "video"  # in messages

    def __init__(self, path: str | Path, fps: float, width: int, height: int, *,
                 crf: int = PREVIEW_CRF, preset: str = "veryfast", gop: int | None = None,
                 bframes: int | None = None, faststart: bool = True,
                 pad_odd: bool = False, fast_yuv: bool = False) -> None:
        self.path = Path(path)
        self.fast_yuv = bool(fast_yuv)
        self.width, self.height = int(width), int(height)
        self.num_frames = 0
        self._container = None
        if self.width <= 0 or self.height <= 0 or (
                not pad_odd and (self.width % 2 or self.height % 2)):
            raise ValueError(f"{self.path}: {self._what} width and height must be "
                             f"{'' if pad_odd else 'even and '}> 0, "
                             f"got {self.width}x{self.height}")
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"{self.path}: {self._what} fps must be > 0, got {fps}")
        self._pad = (self.height % 2, self.width % 2)
        try:
            import av
        except ImportError as e:  # a dependency of the package: a broken install
            raise EpisodeError(f"{self.path}: writing H.264 needs PyAV (pip install av)") from e
        try:
            self._container = av.open(str(self.path), "w", format="mp4",
                                      options={"movflags": "+faststart"} if faststart else {})
            rate = Fraction(float(fps)).limit_denominator(1001)
            stream = self._container.add_stream(PREVIEW_CODEC, rate=rate)
            stream.width, stream.height = self.width + self._pad[1], self.height + self._pad[0]
            stream.pix_fmt = PREVIEW_PIX_FMT
            stream.time_base = 1 / rate
            opts = {"crf": str(int(crf)), "preset": preset}
            if gop is not None:
                stream.codec_context.gop_size = int(gop)
                opts["keyint_min"] = str(int(gop))
            if bframes is not None:
                stream.codec_context.max_b_frames = int(bframes)
                opts["bf"] = str(int(bframes))
            stream.options = opts
            self._stream = stream
        except (OSError, av.error.FFmpegError, ValueError) as e:
            self._abort()
            raise EpisodeError(f"{self.path}: cannot open H.264 {self._what} for writing "
                               f"({type(e).__name__}: {e})") from e

    def write(self, frames: np.ndarray, name: str = "rgb") -> None:
        """Append one frame [H,W,3] or a block [n,H,W,3] (uint8 RGB); ``name`` is used in
        the error message for a bad frame."""
        import av

        if self._container is None:
            raise EpisodeError(f"{self.path}: {self._what} writer is closed")
        a = np.asarray(frames)
        block = a[None] if a.ndim == 3 else a
        if a.ndim not in (3, 4):
            check_rgb(a, self.height, self.width, name)  # raises
        for k, rgb in enumerate(block):
            check_rgb(rgb, self.height, self.width, name if a.ndim == 3 else f"{name}[{k}]")
            if any(self._pad):
                rgb = np.pad(rgb, ((0, self._pad[0]), (0, self._pad[1]), (0, 0)), mode="edge")
            if self.fast_yuv:
                yuv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV_I420)
                frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
            else:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.num_frames
            self._mux(frame)
            self.num_frames += 1

    def _mux(self, frame: Any) -> None:
        """Encode ``frame`` (``None``: flush) and write its packets; the file itself is
        opened at the first packet, so I/O errors surface here."""
        import av

        assert self._container is not None
        try:
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
        except (OSError, av.error.FFmpegError) as e:
            self._abort()
            raise EpisodeError(f"{self.path}: cannot write the H.264 {self._what} "
                               f"({type(e).__name__}: {e})") from e

    def close(self) -> None:
        """Flush the encoder and finish the file (an MP4 is unreadable until then)."""
        if self._container is None:
            return
        try:
            self._mux(None)
        finally:
            self._abort()

    def _abort(self) -> None:
        import av

        if self._container is not None:
            container, self._container = self._container, None
            try:
                container.close()
            except (OSError, ValueError, av.error.FFmpegError):  # a file that never opened
                pass

    def __enter__(self) -> H264Writer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class PreviewWriter(H264Writer):
    """Write RGB uint8 frames [height, width, 3] at ``fps`` to a browser-playable MP4:
    :class:`H264Writer` with the preview settings (crf ``PREVIEW_CRF``, x264 ``veryfast``,
    ``+faststart``); width and height must be even. Lossy: a preview, never read back as
    data. Same interface as :class:`VideoWriter` (``write``, ``close``, context manager)."""

    _what = "preview"

    def __init__(self, path: str | Path, fps: float, width: int, height: int,
                 crf: int = PREVIEW_CRF) -> None:
        super().__init__(path, fps, width, height, crf=crf, preset="veryfast", faststart=True)


def write_preview(path: str | Path, frames: Iterable[np.ndarray] | np.ndarray,
                  fps: float) -> Path:
    """Write RGB uint8 frames [N, H, W, 3] (an array or any iterable of [H, W, 3]) as an
    H.264 preview MP4 (:class:`PreviewWriter`); returns ``path``."""
    it = iter(frames)
    first = next(it, None)
    if first is None:
        raise ValueError(f"{path}: no frames for the preview")
    with PreviewWriter(path, fps, first.shape[1], first.shape[0]) as vw:
        vw.write(first, "frame 0")
        for k, f in enumerate(it, 1):
            vw.write(f, f"frame {k}")
    return Path(path)


def check_rgb(rgb: np.ndarray, height: int, width: int, name: str = "rgb") -> None:
    """Raise ValueError naming ``name`` unless ``rgb`` is uint8 [height, width, 3]."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.shape != (height, width, 3):
        raise ValueError(f"{name}: expected uint8 array of shape {[height, width, 3]}, "
                         f"got {a.dtype} {list(a.shape)}")


def _open(path: str | Path) -> cv2.VideoCapture:
    p = Path(path)
    if not p.is_file():
        raise EpisodeError(f"{p}: video file not found")
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise EpisodeError(f"{p}: cannot decode video")
    return cap


def iter_video(path: str | Path) -> Iterator[np.ndarray]:
    """Yield the frames of a video as RGB uint8 [H, W, 3]. Raises EpisodeError naming the
    file when it cannot be decoded (including a file with no decodable frame)."""
    cap = _open(path)
    try:
        n = 0
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            n += 1
            yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if n == 0:
            raise EpisodeError(f"{path}: cannot decode video (no frames)")
    finally:
        cap.release()


def read_video(path: str | Path) -> np.ndarray:
    """All frames as RGB uint8 [N, H, W, 3]."""
    return np.stack(list(iter_video(path)))


def count_frames(path: str | Path) -> int:
    """Exact number of frames, by decoding (container frame counts can be approximate)."""
    cap = _open(path)
    try:
        n = 0
        while cap.grab():
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise EpisodeError(f"{path}: cannot decode video (no frames)")
    return n


def probe_video(path: str | Path) -> tuple[int, int, int]:
    """(num_frames, width, height) by decoding every frame; EpisodeError when undecodable
    or when frame sizes vary."""
    n, size = 0, None
    for frame in iter_video(path):
        s = (frame.shape[1], frame.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise EpisodeError(f"{path}: frame {n} is {s[0]}x{s[1]}, frame 0 is "
                               f"{size[0]}x{size[1]}")
        n += 1
    assert size is not None
    return n, size[0], size[1]


class VideoReader:
    """Exact random access to frames: decodes forward from the current position and reopens
    for backward jumps (no reliance on container seeking). Use as a context manager or
    call :meth:`close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._cap: cv2.VideoCapture | None = None
        self._next = 0  # index of the frame the next read() returns
        self._len: int | None = None

    def __len__(self) -> int:
        if self._len is None:
            self._len = count_frames(self.path)
        return self._len

    def read(self, i: int) -> np.ndarray:
        """Frame ``i`` as RGB uint8 [H, W, 3]; IndexError when out of range."""
        if i < 0:
            i += len(self)
        if i < 0 or (self._len is not None and i >= self._len):
            raise IndexError(f"{self.path}: frame {i} out of range")
        if self._cap is None or i < self._next:
            self.close()
            self._cap, self._next = _open(self.path), 0
        while self._next < i:
            if not self._cap.grab():
                raise IndexError(f"{self.path}: frame {i} out of range ({self._next} frames)")
            self._next += 1
        ok, bgr = self._cap.read()
        if not ok:
            raise IndexError(f"{self.path}: frame {i} out of range ({self._next} frames)")
        self._next += 1
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
