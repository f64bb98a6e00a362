"""Offline filtering of a tracked 6-D trajectory by its per-frame confidence.

Poses are ``T_world_obj`` [N, 4, 4] (metres); confidences [N] in [0, 1] (1 = given or a
well-supported fit, 0 = not seen: occluded, lost). Both functions return new arrays and
leave the input untouched; with every confidence at 1 (given poses)
:func:`interpolate_low_confidence` returns its input array itself.

- :func:`smooth_track`: confidence-weighted local *linear* regression over a short window
  (positions, and rotations in the tangent space at each frame's rotation). A local line
  reproduces constant-velocity motion exactly, so the smoothing does not lag real motion
  the way a moving average or a causal filter does.
- :func:`interpolate_low_confidence`: frames below a confidence are replaced by the
  interpolation between the nearest confident frames before and after (linear in
  position, spherical-linear in rotation); before the first / after the last confident
  frame the nearest confident pose is held.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = ["interpolate_low_confidence", "smooth_track"]


def smooth_track(poses: np.ndarray, confidence: np.ndarray, half_window: int = 2,
                 min_confidence: float = 0.2) -> np.ndarray:
    """Confidence-weighted local linear fit (window ±``half_window`` frames, tricube
    kernel × confidence) of positions and rotations; frames below ``min_confidence``
    are neither smoothed nor used. A frame keeps its pose when fewer than 3 confident
    frames of its window remain."""
    P = np.asarray(poses, np.float64)
    c = np.asarray(confidence, np.float64)
    out = P.copy()
    N = len(P)
    good = c >= min_confidence
    for i in np.nonzero(good)[0]:
        lo, hi = max(0, i - half_window), min(N, i + half_window + 1)
        j = np.arange(lo, hi)
        j = j[good[j]]
        if len(j) < 3:
            continue
        t = (j - i).astype(np.float64)
        w = c[j] * (1 - (np.abs(t) / (half_window + 1)) ** 3) ** 3
        A = np.stack([np.ones_like(t), t], 1)
        AtW = A.T * w
        M = AtW @ A
        if np.linalg.cond(M) > 1e8:
            continue
        coef = np.linalg.solve(M, AtW @ P[j, :3, 3])
        out[i, :3, 3] = coef[0]
        Ri = Rotation.from_matrix(P[i, :3, :3])
        rv = (Ri.inv() * Rotation.from_matrix(P[j, :3, :3])).as_rotvec()  # tangent at R_i
        coef_r = np.linalg.solve(M, AtW @ rv)
        out[i, :3, :3] = (Ri * Rotation.from_rotvec(coef_r[0])).as_matrix()
    return out


def fill_pose_gaps(poses: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Poses [N, 4, 4] with the frames where ``good`` [N] is false filled from the good
    ones: positions linearly, rotations by slerp, frames before the first / after the last
    good one holding it. Needs at least one good frame; returns a new float64 array."""
    P = np.asarray(poses, np.float64).copy()
    idx = np.flatnonzero(good)
    bad = np.flatnonzero(~np.asarray(good, bool))
    if len(bad) == 0:
        return P
    t = bad.astype(float)
    for k in range(3):
        P[bad, k, 3] = np.interp(t, idx, P[idx, k, 3])
    rots = Slerp(idx.astype(float), Rotation.from_matrix(P[idx, :3, :3]))(
        np.clip(t, idx[0], idx[-1]))
    P[bad, :3, :3] = rots.as_matrix()
    P[bad, 3, :] = (0.0, 0.0, 0.0, 1.0)
    return P


def interpolate_low_confidence(poses: np.ndarray, confidence: np.ndarray,
                               min_confidence: float) -> np.ndarray:
    """Poses [N, 4, 4] with the frames below ``min_confidence`` interpolated from the
    nearest confident frames (:func:`fill_pose_gaps`); the input itself when no frame is
    below, or when none is confident (nothing to interpolate from)."""
    good = np.asarray(confidence, np.float64) >= min_confidence
    if good.all() or not good.any():
        return poses
    return fill_pose_gaps(poses, good)
