"""Scene → simulator alignment: table plane from depth (RANSAC), the paper's TACO rule.

World: z up, metres. Simulator frame ("sim"): z up, origin at the robot base on the
floor, +x from the robot toward the objects. ``T_sim_world`` maps world points into it:
the objects' centre lands ``robot_base_distance_m`` (0.6 m, TACO rule) ahead of the base
on +x; heights are kept (the world z of the table top, measured by the plane fit, is the
simulator's table height). When no table plane is found, the TACO rule's 0.72 m is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.episode import CameraIntrinsics


@dataclass
class Alignment:
    """``T_sim_world`` [4,4]; table top height (world z, metres); how it was found."""

    T_sim_world: np.ndarray
    table_height_m: float
    source: str  # "plane" | "taco_rule"
    inliers: int


def fit_table_plane(pts_w: np.ndarray, iterations: int = 300, inlier_m: float = 0.006,
                    max_tilt_deg: float = 10.0, seed: int = 0) -> tuple[float, int] | None:
    """RANSAC on world points [M, 3]: the horizontal plane (normal within ``max_tilt_deg``
    of +z) with most inliers; returns (median inlier z metres, inliers) or None."""
    if len(pts_w) < 50:
        return None
    rng = np.random.default_rng(seed)
    best_n, best_z = 0, None
    cos_t = np.cos(np.radians(max_tilt_deg))
    for _ in range(iterations):
        a, b, c = pts_w[rng.choice(len(pts_w), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-9 or abs(n[2]) / nn < cos_t:
            continue
        n /= nn
        inl = np.abs((pts_w - a) @ n) < inlier_m
        k = int(inl.sum())
        if k > best_n:
            best_n, best_z = k, float(np.median(pts_w[inl, 2]))
    return (best_z, best_n) if best_z is not None else None


def align_scene(depth: np.ndarray | None, camera: CameraIntrinsics, T_world_cam: np.ndarray,
                objects_centre_w: np.ndarray, exclude: np.ndarray | None = None,
                robot_base_distance_m: float = 0.6, fallback_table_height_m: float = 0.72,
                iterations: int = 300, inlier_m: float = 0.006) -> Alignment:
    """Alignment from one frame's depth (float32 [H,W] m) and the objects' centre
    (world, metres). ``exclude``: bool [H,W] pixels not to use (hand, objects)."""
    table, n = None, 0
    if depth is not None:
        m = depth > 0
        if exclude is not None:
            m &= ~exclude
        vv, uu = np.nonzero(m)
        step = max(1, len(vv) // 20000)
        vv, uu = vv[::step], uu[::step]
        pc = camera.unproject(np.stack([uu, vv], -1).astype(float), depth[vv, uu])
        pw = pc @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        fit = fit_table_plane(pw, iterations, inlier_m)
        if fit is not None and fit[1] > 0.05 * len(pw):
            table, n = fit
    source = "plane" if table is not None else "taco_rule"
    if table is None:
        table = fallback_table_height_m
    # +x_sim: horizontal direction from the camera (the human) to the objects' centre
    d = np.asarray(objects_centre_w, float)[:2] - T_world_cam[:2, 3]
    yaw = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 1e-6 else 0.0
    c, s = np.cos(-yaw), np.sin(-yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.array([objects_centre_w[0], objects_centre_w[1], 0.0])
    T[0, 3] += robot_base_distance_m
    return Alignment(T, float(table), source, int(n))
