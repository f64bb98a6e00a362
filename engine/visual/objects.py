"""The twin's objects seen through the episode camera, with nothing else in the scene:
per pixel which object and its depth (the object layer of human removal)."""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from .pinhole import PinholeRenderer
from .removal import ObjectLayer


def object_layer(meshes: dict[str, trimesh.Trimesh], T_world_obj: dict[str, np.ndarray],
                 K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int
                 ) -> ObjectLayer:
    """Render every object of ``T_world_obj`` (name → [N,4,4]) at its poses: object index
    (−1 none) and z-depth (m) per pixel of every frame."""
    names = [n for n in T_world_obj if n in meshes]
    spec = mujoco.MjSpec()
    for k, n in enumerate(names):
        mh = spec.add_mesh()
        mh.name = f"m{k}"
        mh.uservert = np.asarray(meshes[n].vertices, np.float32).ravel()
        mh.userface = np.asarray(meshes[n].faces, np.int32).ravel()
        b = spec.worldbody.add_body()
        b.name = f"o{k}"
        b.mocap = True
        g = b.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mh.name
        g.contype = g.conaffinity = 0
    m = spec.compile()
    d = mujoco.MjData(m)
    N = len(T_world_cam)
    ids = np.full((N, height, width), -1, np.int8)
    depth = np.zeros((N, height, width), np.float32)
    poses = np.stack([np.asarray(T_world_obj[n], float)[:N] for n in names]) if names else \
        np.zeros((0, N, 4, 4))
    geom_of = np.array([m.body_geomadr[m.body(f"o{k}").id] for k in range(len(names))])
    lut = np.full(m.ngeom + 1, -1, np.int8)
    lut[geom_of + 1] = np.arange(len(names))
    with PinholeRenderer(m, K, width, height, skybox=False) as r:
        for t in range(N):
            for k in range(len(names)):
                T = poses[k, t]
                d.mocap_pos[k] = T[:3, 3]
                x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
                d.mocap_quat[k] = [w, x, y, z]
            mujoco.mj_kinematics(m, d)
            _, depth[t] = r.render(d, T_world_cam[t], depth=True)
            ids[t] = lut[r.geom_ids(d, T_world_cam[t]) + 1]
    return ObjectLayer(ids, depth, poses, names)
