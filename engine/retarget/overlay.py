"""Overlay video of a retargeting: the human hand vs the retargeted robot hand, in the
episode's own camera.

Left: the episode frame with the tracked human skeleton. Right: the same frame with the
robot hand (any embodiment, posed by ``q_ref``, world frame) rendered by MuJoCo at the episode's intrinsics and
``T_world_cam`` and alpha-blended where it is visible, the human skeleton drawn thin on top.
The robot is rendered alone (no scene), so it is drawn over everything — an overlay, not
the occlusion-correct robot video of the visual branch.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from engine.episode import Episode
from engine.episode.draw import draw_skeleton, put_label
from engine.episode.video import PreviewWriter
from engine.robots import XHAND, Embodiment

ROBOT_ALPHA = 0.65
_CV_TO_MJ = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> MuJoCo camera axes


def _robot_model(sides: list[str], width: int, height: int, fovy_deg: float,
                 robot: Embodiment) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    for side in sides:
        robot.build(spec, side, pos=(0.0, 0.0, 0.0), gravcomp=False)
    cam = spec.worldbody.add_camera()
    cam.name = "episode"
    cam.fovy = fovy_deg  # MuJoCo's unit for fovy is degrees
    return spec.compile()


def write_overlay(ep: Episode, q_ref: dict[str, np.ndarray], path: str | Path,
                  max_frames: int | None = None, robot: Embodiment = XHAND) -> Path:
    """Write the side-by-side overlay mp4 for the hands in ``q_ref`` (side → [N,nq] joint
    values of ``robot``)."""
    W, H = ep.camera.width, ep.camera.height
    K = ep.camera.K
    fovy = math.degrees(2.0 * math.atan(0.5 * H / K[1, 1]))
    sides = list(q_ref)
    m = _robot_model(sides, W, H, fovy, robot)
    d = mujoco.MjData(m)
    adr = {s: m.jnt_qposadr[m.joint(f"{s}_wrist_x").id] for s in sides}
    n = ep.num_frames if max_frames is None else min(ep.num_frames, int(max_frames))
    path = Path(path)
    with mujoco.Renderer(m, H, W) as r, PreviewWriter(path, ep.fps, 2 * W, H) as vw:
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        for i in range(n):
            rgb = ep.read_rgb(i)
            T = ep.camera_poses[i]
            m.cam_pos[0] = T[:3, 3]
            q = Rotation.from_matrix(T[:3, :3] @ _CV_TO_MJ).as_quat()
            m.cam_quat[0] = [q[3], q[0], q[1], q[2]]
            for s in sides:
                d.qpos[adr[s]:adr[s] + robot.nq] = q_ref[s][i]
            mujoco.mj_forward(m, d)
            r.update_scene(d, "episode")
            robot_rgb = r.render()
            r.enable_segmentation_rendering()
            r.update_scene(d, "episode")
            seg = r.render()[..., 0]
            r.disable_segmentation_rendering()
            vis = seg >= 0
            left = rgb.copy()
            right = rgb.copy()
            right[vis] = (ROBOT_ALPHA * robot_rgb[vis] + (1 - ROBOT_ALPHA) * rgb[vis]).astype(np.uint8)
            for s, k in zip(ep.meta.hands, ep.meta.hand_slots):
                kp = ep.hands.keypoints[i, k].astype(np.float64)
                if ep.hands.confidence[i, k] >= 0:
                    draw_skeleton(left, kp, T, K, color=(0, 255, 0))
                    draw_skeleton(right, kp, T, K, color=(0, 160, 0))
            for img, label in ((left, "human"), (right, f"retargeted {robot.name}")):
                put_label(img, label, (6, 16))
            vw.write(np.concatenate([left, right], axis=1))
    return path
