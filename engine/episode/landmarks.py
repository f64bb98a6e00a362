"""The 21 hand landmarks of the episode format and mappings from other conventions.

Our order is MediaPipe's. Index tables map *into* our order: ``ours[..., i, :] =
other[..., TABLE[i], :]``; ``-1`` marks a landmark of ours the other convention lacks.
"""

from __future__ import annotations

import numpy as np

#: Our landmark order (== MediaPipe Hands).
LANDMARK_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)
NUM_LANDMARKS = len(LANDMARK_NAMES)
LANDMARK_INDEX: dict[str, int] = {n: i for i, n in enumerate(LANDMARK_NAMES)}

#: MediaPipe Hands order (identical to ours).
MEDIAPIPE_NAMES: tuple[str, ...] = LANDMARK_NAMES
MEDIAPIPE_TO_OURS = np.arange(NUM_LANDMARKS, dtype=np.int64)

#: Aria MPS hand-tracking landmark order.
ARIA_NAMES: tuple[str, ...] = (
    "thumb_fingertip", "index_fingertip", "middle_fingertip", "ring_fingertip",
    "pinky_fingertip", "wrist",
    "thumb_intermediate", "thumb_distal",
    "index_proximal", "index_intermediate", "index_distal",
    "middle_proximal", "middle_intermediate", "middle_distal",
    "ring_proximal", "ring_intermediate", "ring_distal",
    "pinky_proximal", "pinky_intermediate", "pinky_distal",
    "palm_center",
)

#: Aria name for each of our landmarks (None: no Aria counterpart).
OURS_FROM_ARIA_NAME: dict[str, str | None] = {
    "wrist": "wrist",
    "thumb_cmc": None,
    "thumb_mcp": "thumb_intermediate",
    "thumb_ip": "thumb_distal",
    "thumb_tip": "thumb_fingertip",
    **{
        f"{f}_{ours}": f"{f}_{aria}"
        for f in ("index", "middle", "ring", "pinky")
        for ours, aria in (("mcp", "proximal"), ("pip", "intermediate"),
                           ("dip", "distal"), ("tip", "fingertip"))
    },
}

#: ``ours[i] = aria[ARIA_TO_OURS[i]]``; -1 for thumb_cmc (estimated, see aria_to_ours).
ARIA_TO_OURS = np.array(
    [ARIA_NAMES.index(a) if a is not None else -1
     for a in (OURS_FROM_ARIA_NAME[n] for n in LANDMARK_NAMES)],
    dtype=np.int64,
)
#: ``aria[j] = ours[OURS_TO_ARIA[j]]``; -1 for palm_center (no counterpart in ours).
OURS_TO_ARIA = np.array(
    [int(np.flatnonzero(ARIA_TO_OURS == j)[0]) if j in ARIA_TO_OURS else -1
     for j in range(NUM_LANDMARKS)],
    dtype=np.int64,
)

#: thumb_cmc = wrist + THUMB_CMC_FRACTION * (thumb_mcp - wrist) when converting from Aria.
THUMB_CMC_FRACTION = 0.4


def aria_to_ours(kp_aria: np.ndarray) -> np.ndarray:
    """Reorder Aria MPS landmarks ``[..., 21, 3]`` into ours ``[..., 21, 3]`` (same units,
    same frame, same dtype). Aria's palm_center is dropped; our thumb_cmc, which Aria lacks,
    is placed on the wrist→thumb_mcp segment at :data:`THUMB_CMC_FRACTION` (0.4). NaNs
    propagate."""
    kp = np.asarray(kp_aria)
    if kp.ndim < 2 or kp.shape[-2:] != (NUM_LANDMARKS, 3):
        raise ValueError(f"kp_aria: expected shape [..., 21, 3], got {list(kp.shape)}")
    if not np.issubdtype(kp.dtype, np.floating):
        kp = kp.astype(np.float64)
    out = kp[..., np.where(ARIA_TO_OURS >= 0, ARIA_TO_OURS, 0), :].copy()
    wrist = out[..., LANDMARK_INDEX["wrist"], :]
    mcp = out[..., LANDMARK_INDEX["thumb_mcp"], :]
    out[..., LANDMARK_INDEX["thumb_cmc"], :] = wrist + THUMB_CMC_FRACTION * (mcp - wrist)
    return out


def mediapipe_to_ours(kp_mp: np.ndarray) -> np.ndarray:
    """MediaPipe ``[..., 21, 3]`` → ours (identity order; returns a copy)."""
    kp = np.asarray(kp_mp)
    if kp.ndim < 2 or kp.shape[-2:] != (NUM_LANDMARKS, 3):
        raise ValueError(f"kp_mp: expected shape [..., 21, 3], got {list(kp.shape)}")
    return kp[..., MEDIAPIPE_TO_OURS, :].copy()
