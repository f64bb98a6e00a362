"""Per-frame PNG images of an episode: depth (uint16), masks and label images (uint8).

Files are named ``000000.png``, ``000001.png``, ... (frame index, 6 digits).
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from .errors import EpisodeError

FRAME_NAME_RE = re.compile(r"^(\d{6})\.png$")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_COLOR_TYPES = {0: "grey", 2: "RGB", 3: "palette", 4: "grey+alpha", 6: "RGBA"}


def frame_name(i: int) -> str:
    """File name of frame ``i``: ``"000012.png"``."""
    return f"{i:06d}.png"


def frame_files(folder: Path) -> list[Path]:
    """The ``NNNNNN.png`` files of a folder, sorted by frame index (other files ignored)."""
    return sorted((p for p in folder.iterdir() if FRAME_NAME_RE.match(p.name)),
                  key=lambda p: int(p.name[:6]))


def png_header(path: Path) -> tuple[int, int, int, str] | None:
    """(width, height, bit depth, colour type name) from the PNG header, without decoding;
    None if the file is not a PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
    except OSError:
        return None
    if len(head) < 26 or head[:8] != _PNG_MAGIC or head[12:16] != b"IHDR":
        return None
    w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    return w, h, head[24], _COLOR_TYPES.get(head[25], f"type {head[25]}")


def depth_to_png16(depth_m: np.ndarray, scale_m: float) -> np.ndarray:
    """Metric z-depth [H, W] (metres) → uint16 with value = round(depth / scale_m).
    Non-finite, <= 0, or beyond 65535 * scale_m → 0 (invalid)."""
    d = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.round(d / scale_m)
    valid = np.isfinite(q) & (q >= 1) & (q <= np.iinfo(np.uint16).max)
    return np.where(valid, q, 0).astype(np.uint16)


def write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise EpisodeError(f"{path}: cannot write PNG")


def read_png(path: Path, dtype: type[np.generic]) -> np.ndarray:
    """Single-channel PNG of the given dtype; EpisodeError naming the file otherwise."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise EpisodeError(f"{path}: cannot read PNG")
    if img.ndim != 2 or img.dtype != dtype:
        raise EpisodeError(f"{path}: expected single-channel {np.dtype(dtype)} PNG, "
                           f"got {img.dtype} {list(img.shape)}")
    return img


def read_depth_png(path: Path, scale_m: float) -> np.ndarray:
    """uint16 depth PNG → float32 metres [H, W]; 0.0 marks invalid pixels."""
    return read_png(path, np.uint16).astype(np.float32) * np.float32(scale_m)
