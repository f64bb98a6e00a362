"""Scripted wrist paths and finger postures for the synthetic human.

A plan is a list of keyframes (time s, wrist pose T_world_wrist, finger targets rad);
between keyframes the wrist position follows a minimum-jerk profile, the orientation a
slerp with the same time warp, and finger targets a smoothstep blend. The fingers are
position-controlled with limited torque, so closing targets "beyond contact" squeeze
the object and stop on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

# Finger posture presets, 20 values in ``hand.joint_names`` order:
# thumb (cmc_abd, cmc_opp, mcp, ip), then index/middle/ring/pinky (abd, mcp, pip, dip).
def _posture(thumb, index, middle=None, ring=None, pinky=None) -> np.ndarray:
    middle = index if middle is None else middle
    ring = middle if ring is None else ring
    pinky = ring if pinky is None else pinky
    return np.array(list(thumb) + list(index) + list(middle) + list(ring) + list(pinky), float)


POSTURES: dict[str, np.ndarray] = {
    "relaxed": _posture((0.35, 0.15, 0.15, 0.15), (0.05, 0.20, 0.30, 0.15),
                        (0.0, 0.25, 0.35, 0.2), (-0.05, 0.3, 0.4, 0.2), (-0.1, 0.35, 0.45, 0.2)),
    "open": _posture((-0.30, -0.35, 0.0, 0.0), (0.08, -0.05, 0.05, 0.05),
                     (0.0, -0.05, 0.05, 0.05), (-0.08, -0.05, 0.05, 0.05), (-0.15, -0.05, 0.05, 0.05)),
    # power (cylindrical) wrap: targets beyond contact
    "wrap": _posture((0.85, 0.85, 0.6, 0.7), (0.0, 1.35, 1.55, 1.1)),
    # hook: MCP nearly straight, PIP/DIP curled
    "hook": _posture((0.25, 0.0, 0.1, 0.1), (0.0, 0.35, 1.7, 1.2)),
    "unhook": _posture((0.25, 0.0, 0.1, 0.1), (0.0, 0.35, 0.7, 0.4)),
}


@dataclass
class Keyframe:
    t: float
    pos: np.ndarray  # wrist position, world, m
    R: np.ndarray  # wrist orientation R_world_wrist
    fingers: np.ndarray  # 20 finger targets, rad
    label: str = ""


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class WristPlan:
    """Piecewise minimum-jerk interpolation of keyframes."""

    def __init__(self, keyframes: list[Keyframe], feedback: list | None = None):
        if len(keyframes) < 2:
            raise ValueError("a plan needs at least two keyframes")
        ts = [k.t for k in keyframes]
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"keyframe times must increase, got {ts}")
        self.keyframes = keyframes
        # Visual feedback of the human: (time s, object name, planned world position of an
        # object point[, that point in the object frame — default the origin]).
        # At that time the remaining path is shifted by (planned − observed) position, the
        # way a person corrects for an object that settled differently in the hand.
        self.feedback = list(feedback or [])

    def shift_after(self, t: float, delta: np.ndarray) -> None:
        """Translate every keyframe later than t by ``delta`` (m)."""
        for k in self.keyframes:
            if k.t > t:
                k.pos = k.pos + delta

    @property
    def duration(self) -> float:
        return self.keyframes[-1].t

    def scaled(self, factor: float) -> "WristPlan":
        return WristPlan([Keyframe(k.t * factor, k.pos.copy(), k.R, k.fingers, k.label)
                          for k in self.keyframes],
                         [(f[0] * factor,) + tuple(f[1:]) for f in self.feedback])

    def phase(self, t: float) -> str:
        """Label of the segment that ends at the next keyframe after t."""
        for k in self.keyframes:
            if t <= k.t:
                return k.label
        return self.keyframes[-1].label

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        kf = self.keyframes
        if t <= kf[0].t:
            return kf[0].pos.copy(), kf[0].R.copy(), kf[0].fingers.copy()
        if t >= kf[-1].t:
            return kf[-1].pos.copy(), kf[-1].R.copy(), kf[-1].fingers.copy()
        i = int(np.searchsorted([k.t for k in kf], t, side="right")) - 1
        a, b = kf[i], kf[i + 1]
        s = (t - a.t) / (b.t - a.t)
        s = min(max(s, 0.0), 1.0)
        w = float(np.clip(_min_jerk(np.array(s)), 0.0, 1.0))
        pos = (1 - w) * a.pos + w * b.pos
        rots = Rotation.from_matrix(np.stack([a.R, b.R]))
        R = Slerp([0.0, 1.0], rots)([w]).as_matrix()[0]
        sf = s * s * (3 - 2 * s)
        fingers = (1 - sf) * a.fingers + sf * b.fingers
        return pos, R, fingers


def frame_from_axes(x_axis, z_axis) -> np.ndarray:
    """Rotation with columns (x, y = z × x, z) from a distal x and a dorsal z (orthogonalised)."""
    x = np.asarray(x_axis, float)
    x = x / np.linalg.norm(x)
    z = np.asarray(z_axis, float)
    z = z - z.dot(x) * x
    z = z / np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)
