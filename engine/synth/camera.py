"""Egocentric head camera: an Aria-like undistorted pinhole on a head with natural motion.

Intrinsics: square pixels, principal point at the image centre, focal length from the
configured horizontal field of view. Head motion: eye position sways a few centimetres
(breathing, posture) and the gaze follows a low-pass blend of the workspace centre and
the hand, plus small saccade-free jitter (smooth sums of sines), so the workspace stays
in view. Camera poses are ``T_world_cam`` in the OpenCV convention (x right, y down,
z forward).
"""

from __future__ import annotations

import numpy as np


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """Pinhole K (pixels) for a horizontal field of view (degrees)."""
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def fovy_deg(K: np.ndarray, height: int) -> float:
    return float(np.degrees(2 * np.arctan(0.5 * height / K[1, 1])))


def look_at_cv(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """T_world_cam (OpenCV) looking from ``eye`` at ``target`` with world z up."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0, 0, 1.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, amp: float, fmin=0.1, fmax=0.6, n=3):
    out = np.zeros_like(t)
    for _ in range(n):
        f = rng.uniform(fmin, fmax)
        out += np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) / n
    return amp * out


def head_trajectory(rng: np.random.Generator, t: np.ndarray, hand_path: np.ndarray,
                    workspace_center: np.ndarray, eye_height_m: float,
                    eye_y_m: float = -0.36, gaze_hand_weight: float = 0.45,
                    sway_m: float = 0.02, gaze_jitter_m: float = 0.03,
                    roll_deg: float = 2.5) -> np.ndarray:
    """[N,4,4] T_world_cam for frame times ``t`` (s) given the planned hand path [N,3]."""
    n = len(t)
    eye0 = np.array([rng.uniform(-0.04, 0.06), eye_y_m + rng.uniform(-0.03, 0.03), eye_height_m])
    eye = np.stack([eye0[0] + _smooth_noise(rng, t, sway_m),
                    eye0[1] + _smooth_noise(rng, t, sway_m),
                    eye0[2] + _smooth_noise(rng, t, sway_m * 0.5)], axis=1)
    gaze_raw = (1 - gaze_hand_weight) * workspace_center[None] + gaze_hand_weight * hand_path
    # first-order low-pass (time constant ~0.5 s) both ways for a lag-free smooth gaze
    alpha = 1 - np.exp(-(t[1] - t[0] if n > 1 else 1 / 30) / 0.5)
    g = gaze_raw.copy()
    for i in range(1, n):
        g[i] = g[i - 1] + alpha * (gaze_raw[i] - g[i - 1])
    for i in range(n - 2, -1, -1):
        g[i] = g[i + 1] + alpha * (g[i] - g[i + 1])
    g = g + np.stack([_smooth_noise(rng, t, gaze_jitter_m, 0.2, 0.8) for _ in range(3)], axis=1)
    roll = np.radians(roll_deg) * _smooth_noise(rng, t, 1.0, 0.05, 0.3)
    return np.stack([look_at_cv(eye[i], g[i], roll[i]) for i in range(n)])
