"""Quality checks of a synthetic episode against its own ground truth.

- ``keypoints_in_mask``: fraction of visible projected (noise-free) landmarks that fall
  inside the true arm/hand mask. Visible = inside the image and not occluded: the
  landmark's camera depth is at most the rendered depth + ``occlusion_tol_m`` (landmarks
  sit inside the fingers, up to ~1 cm under the skin).
- ``object_mask_iou``: each object's written mesh (``objects/<name>.obj``) is re-rendered
  on its own at its true pose with the episode's K and ``T_world_cam``; a pixel counts as
  visible where that depth is not behind the episode's depth map (occlusion by the hand
  or other objects). IoU against the true object mask, averaged over frames where the
  object covers at least ``min_pixels`` in either mask.
"""

from __future__ import annotations

import mujoco
import numpy as np

from engine.episode import Episode
from engine.synth.camera import fovy_deg
from engine.synth.render import FrameRenderer
from engine.synth.scene import CV_TO_MJ_CAM, quat_wxyz


def keypoints_in_mask(ep: Episode, stride: int = 1, occlusion_tol_m: float = 0.02) -> dict:
    kp = ep.gt_keypoints()
    K = ep.camera.K
    W, H = ep.camera.width, ep.camera.height
    inside = visible = 0
    for k in range(0, ep.num_frames, stride):
        depth = ep.depth(k)
        mask = ep.gt_human_mask(k)
        for slot in range(2):
            pts = kp[k, slot]
            if not np.all(np.isfinite(pts)):
                continue
            T_cam_world = np.linalg.inv(ep.camera_poses[k])
            pc = pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
            ok = pc[:, 2] > 0.05
            uv = pc[:, :2] / np.where(ok, pc[:, 2], 1.0)[:, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            u = np.round(uv[:, 0]).astype(int)
            v = np.round(uv[:, 1]).astype(int)
            ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
            for i in np.nonzero(ok)[0]:
                if depth is not None and pc[i, 2] > depth[v[i], u[i]] + occlusion_tol_m:
                    continue
                visible += 1
                inside += bool(mask[v[i], u[i]])
    return {"keypoints_in_mask": inside / visible if visible else float("nan"),
            "visible_keypoints": visible}


def _mesh_world(ep: Episode):
    """A MuJoCo model holding only the episode's meshes (mocap bodies) and its camera."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.visual.global_.offwidth = max(ep.camera.width, 640)
    spec.visual.global_.offheight = max(ep.camera.height, 480)
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 50.0
    spec.stat.extent = 1.0
    names = list(ep.gt_meta()["labels"])
    meshes = ep.meshes()
    for name in names:
        m = meshes[name]
        me = spec.add_mesh()
        me.name = name
        me.uservert = np.asarray(m.vertices, np.float32).ravel()
        me.userface = np.asarray(m.faces, np.int32).ravel()
        b = spec.worldbody.add_body()
        b.name = name
        b.mocap = True
        g = b.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = name
        g.contype = g.conaffinity = 0
    cam_body = spec.worldbody.add_body()
    cam_body.name = "cam"
    cam_body.mocap = True
    c = cam_body.add_camera()
    c.name = "cam"
    c.fovy = fovy_deg(ep.camera.K, ep.camera.height)
    model = spec.compile()
    return model, names


def object_mask_iou(ep: Episode, stride: int = 2, min_pixels: int = 30,
                    occlusion_tol_m: float = 0.004) -> dict:
    model, names = _mesh_world(ep)
    data = mujoco.MjData(model)
    poses = ep.gt_object_poses()
    geom_of = {n: model.body(n).id for n in names}
    per_obj: dict[str, list[float]] = {n: [] for n in names}
    with FrameRenderer(model, ep.camera.width, ep.camera.height) as rnd:
        for k in range(0, ep.num_frames, stride):
            for name in names:
                mid = model.body_mocapid[model.body(name).id]
                data.mocap_pos[mid] = poses[name][k][:3, 3]
                data.mocap_quat[mid] = quat_wxyz(poses[name][k][:3, :3])
            mid = model.body_mocapid[model.body("cam").id]
            T = ep.camera_poses[k]
            data.mocap_pos[mid] = T[:3, 3]
            data.mocap_quat[mid] = quat_wxyz(T[:3, :3] @ CV_TO_MJ_CAM)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            _, depth_r = rnd.rgb_depth(data, "cam", depth=True)
            gid = rnd.geom_ids(data, "cam")
            depth_t = ep.depth(k)
            labels = ep.gt_object_labels(k)
            visible = depth_r <= depth_t + occlusion_tol_m
            for i, name in enumerate(names):
                body = geom_of[name]
                pred = (gid >= 0) & (model.geom_bodyid[np.maximum(gid, 0)] == body) & visible
                true = labels == i + 1
                union = np.logical_or(pred, true).sum()
                if union < min_pixels:
                    continue
                per_obj[name].append(np.logical_and(pred, true).sum() / union)
    means = {n: float(np.mean(v)) for n, v in per_obj.items() if v}
    allv = [x for v in per_obj.values() for x in v]
    return {"object_mask_iou": float(np.mean(allv)) if allv else float("nan"),
            "object_mask_iou_per_object": means}
