"""Drawing helpers shared by the previews: the projected 21-landmark hand skeleton."""

from __future__ import annotations

import cv2
import numpy as np

# MediaPipe-order skeleton edges (engine.episode.landmarks)
SKELETON = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (5, 9), (9, 10),
            (10, 11), (11, 12), (9, 13), (13, 14), (14, 15), (15, 16), (13, 17), (0, 17),
            (17, 18), (18, 19), (19, 20)]


def draw_skeleton(img: np.ndarray, kp_world: np.ndarray, T_world_cam: np.ndarray,
                  K: np.ndarray, color=(0, 255, 0)) -> np.ndarray:
    """Draw the 21-landmark skeleton (world metres) projected with K, T_world_cam."""
    if not np.all(np.isfinite(kp_world)):
        return img
    T_cam_world = np.linalg.inv(T_world_cam)
    pc = kp_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    if np.any(pc[:, 2] <= 0.01):
        return img
    uv = pc[:, :2] / pc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    s = max(1, img.shape[1] // 320)
    pts = np.round(uv).astype(int)
    for a, b in SKELETON:
        cv2.line(img, tuple(pts[a]), tuple(pts[b]), color, s, cv2.LINE_AA)
    for p in pts:
        cv2.circle(img, tuple(p), s + 1, (255, 255, 255), -1, cv2.LINE_AA)
    return img


def put_label(img: np.ndarray, text: str, org: tuple[int, int],
              rgb: tuple[int, int, int] = (255, 255, 255), scale: float = 0.45,
              shadow: bool = True) -> None:
    """Text readable on any background: a one-pixel black shadow on four sides, then the
    text (same thickness, so the glyphs line up; Hershey glyph advances grow with
    thickness). ``shadow=False``: plain text (plots on white)."""
    x, y = org
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1), (1, 1)) if shadow else ():
        cv2.putText(img, text, (x + dx, y + dy), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1,
                    cv2.LINE_AA)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, rgb, 1, cv2.LINE_AA)
