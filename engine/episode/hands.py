"""Hand tracks (``hands.npz``) and the hand (wrist) frame.

Arrays, N frames, slot 0 = left hand, slot 1 = right hand:
- ``keypoints``  [N,2,21,3] float32, world frame, metres, landmark order of
  :data:`~engine.episode.landmarks.LANDMARK_NAMES`;
- ``wrist_pose`` [N,2,4,4] float64, ``T_world_wrist``;
- ``confidence`` [N,2] float32 in [0, 1], or -1 where the hand is missing (then keypoints and
  wrist_pose may be NaN).

Hand frame: origin at the wrist joint centre, +x distal (toward the middle-finger MCP),
+z dorsal (out of the back of the hand), y = z × x (toward the thumb for the right hand,
toward the little finger for the left hand).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .landmarks import LANDMARK_INDEX, NUM_LANDMARKS
from .meta import HAND_SLOTS

HAND_ARRAYS = ("keypoints", "wrist_pose", "confidence")
MISSING = -1.0  # confidence value of a missing hand


def hand_array_problems(arrays: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    """Structural checks of the three hand arrays: presence, dtype kind, shape, common N.
    Returns ``(field, message)`` pairs (empty when fine). Content checks live in validate."""
    out: list[tuple[str, str]] = []
    tails = {"keypoints": (2, NUM_LANDMARKS, 3), "wrist_pose": (2, 4, 4), "confidence": (2,)}
    for name, tail in tails.items():
        if name not in arrays:
            out.append((name, "missing array"))
            continue
        a = arrays[name]
        if not np.issubdtype(a.dtype, np.floating):
            out.append((name, f"dtype {a.dtype}, expected a float type"))
        elif a.ndim != 1 + len(tail) or a.shape[1:] != tail or a.shape[0] == 0:
            want = "[N," + ",".join(map(str, tail)) + "]"
            out.append((name, f"shape {list(a.shape)}, expected {want} with N > 0"))
    return out


@dataclass(eq=False)
class HandTracks:
    """Per-frame tracks of both hand slots (see module docstring for shapes and frames)."""

    keypoints: np.ndarray
    wrist_pose: np.ndarray
    confidence: np.ndarray

    def __post_init__(self) -> None:
        self.keypoints = np.asarray(self.keypoints, dtype=np.float32)
        self.wrist_pose = np.asarray(self.wrist_pose, dtype=np.float64)
        self.confidence = np.asarray(self.confidence, dtype=np.float32)
        problems = hand_array_problems(self.as_dict())
        if problems:
            field, msg = problems[0]
            raise ValueError(f"{field}: {msg}")
        n = {a.shape[0] for a in (self.keypoints, self.wrist_pose, self.confidence)}
        if len(n) != 1:
            raise ValueError(f"hand arrays disagree on the number of frames: {sorted(n)}")

    @classmethod
    def missing(cls, num_frames: int) -> HandTracks:
        """Tracks with both hands missing in every frame (NaN arrays, confidence -1)."""
        return cls(
            np.full((num_frames, 2, NUM_LANDMARKS, 3), np.nan, np.float32),
            np.full((num_frames, 2, 4, 4), np.nan, np.float64),
            np.full((num_frames, 2), MISSING, np.float32),
        )

    @property
    def num_frames(self) -> int:
        return int(self.confidence.shape[0])

    def present(self, hand: str | int) -> np.ndarray:
        """[N] bool: frames where the hand (``"left"``/``"right"`` or slot) is tracked."""
        return self.confidence[:, slot(hand)] >= 0

    def as_dict(self) -> dict[str, np.ndarray]:
        return {"keypoints": self.keypoints, "wrist_pose": self.wrist_pose,
                "confidence": self.confidence}

    def save(self, path: str | Path) -> None:
        """Write ``hands.npz`` (compressed)."""
        np.savez_compressed(path, **self.as_dict())

    @classmethod
    def load(cls, path: str | Path) -> HandTracks:
        with np.load(path, allow_pickle=False) as z:
            return cls(z["keypoints"], z["wrist_pose"], z["confidence"])


def slot(hand: str | int) -> int:
    """Slot index of a hand: ``"left"`` → 0, ``"right"`` → 1 (ints pass through)."""
    if isinstance(hand, (int, np.integer)):
        if hand not in (0, 1):
            raise ValueError(f"hand slot must be 0 or 1, got {hand}")
        return int(hand)
    if hand not in HAND_SLOTS:
        raise ValueError(f"hand must be 'left' or 'right', got {hand!r}")
    return HAND_SLOTS.index(hand)


def wrist_pose_from_keypoints(keypoints: np.ndarray, hand: str | int) -> np.ndarray:
    """Hand frame ``T_world_wrist`` [..., 4, 4] from keypoints [..., 21, 3] (world, metres).

    Origin = wrist landmark; x = unit(middle_mcp - wrist); y = the index_mcp - pinky_mcp
    direction (right hand) or its negative (left hand), orthogonalised against x; z = x × y
    (dorsal). Degenerate or NaN input gives NaN.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape[-2:] != (NUM_LANDMARKS, 3):
        raise ValueError(f"keypoints: expected shape [..., 21, 3], got {list(kp.shape)}")
    i = LANDMARK_INDEX
    wrist = kp[..., i["wrist"], :]
    x = kp[..., i["middle_mcp"], :] - wrist
    lateral = kp[..., i["index_mcp"], :] - kp[..., i["pinky_mcp"], :]
    if slot(hand) == 0:
        lateral = -lateral
    with np.errstate(invalid="ignore", divide="ignore"):
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
        y = lateral - np.sum(lateral * x, axis=-1, keepdims=True) * x
        y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    z = np.cross(x, y)
    T = np.zeros(kp.shape[:-2] + (4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, wrist
    T[..., 3, 3] = 1.0
    bad = ~np.all(np.isfinite(T), axis=(-2, -1))
    T[bad] = np.nan
    return T
