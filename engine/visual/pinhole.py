"""Offscreen MuJoCo rendering through an OpenCV pinhole camera (K, T_model_cam).

MuJoCo's cameras are defined by a vertical field of view with the principal point at the
image centre. Here the scene camera's frustum is set from K directly (near-plane extents
from fx, fy, cx, cy, the principal point anywhere), so a rendered pixel lands where
``K @ inv(T_model_cam)`` projects it: measured to 0.1 px on off-centre markers
(tests/test_visual.py). Pixel convention as ``engine.episode.camera`` (OpenCV's): pixel
(i, j) is centred at u = i, v = j, so the image spans u ∈ [−½, W − ½].
``mjvGLCamera.frustum_width`` is the half-width.

Shadows, reflections and multisampling are off (on the CPU, llvmpipe, the shadow map
dominates; without multisampling every pass rasterises the same pixels).
"""

from __future__ import annotations

import mujoco
import numpy as np

from engine.synth.render import HIDDEN_GROUP, FrameRenderer  # HIDDEN_GROUP: not drawn


class PinholeRenderer(FrameRenderer):
    """RGB (uint8 [H,W,3]), z-depth (float32 [H,W] m, 0 = nothing) and geom-id maps
    (int32 [H,W], −1 = nothing) of ``model`` seen by a pinhole camera: the passes of
    :class:`FrameRenderer` with the view given as ``T_model_cam`` (OpenCV axes) instead of
    a model camera's name. ``hide(geoms)`` takes geoms out of the next renders (the
    differential pass), ``show()`` restores."""

    def __init__(self, model: mujoco.MjModel, K: np.ndarray, width: int, height: int,
                 near_m: float = 0.01, far_m: float = 20.0, skybox: bool = True) -> None:
        self.K = np.asarray(K, float)
        width, height = int(width), int(height)
        if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        # no multisampling: colour, depth and segmentation passes then cover exactly the
        # same pixels (the blend mask is hard anyway), and llvmpipe renders twice as fast
        model.vis.quality.offsamples = 0
        super().__init__(model, width, height, shadows=False, maxgeom=4000)
        self.near, self.far = float(near_m), float(far_m)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZERONEAR
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = skybox  # off: depth 0 = nothing
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._group0 = model.geom_group.copy()

    def hide(self, geoms: np.ndarray) -> None:
        """Do not draw ``geoms`` (ids) until :meth:`show`."""
        self.model.geom_group[np.asarray(geoms, int)] = HIDDEN_GROUP

    def show(self) -> None:
        self.model.geom_group[:] = self._group0

    def _update(self, data: mujoco.MjData, T_model_cam: np.ndarray) -> None:
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        R, p = T_model_cam[:3, :3], T_model_cam[:3, 3]
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        n, W, H = self.near, self.width, self.height
        left, right = (-0.5 - cx) / fx * n, (W - 0.5 - cx) / fx * n
        top, bottom = (cy + 0.5) / fy * n, (cy + 0.5 - H) / fy * n
        for c in self._scene.camera[:2]:
            c.pos[:] = p
            c.forward[:] = R[:, 2]  # OpenCV +z = optical axis
            c.up[:] = -R[:, 1]  # OpenCV +y points down the image
            c.orthographic = 0
            c.frustum_near, c.frustum_far = n, self.far
            c.frustum_center = 0.5 * (left + right)
            c.frustum_width = 0.5 * (right - left)  # half-width
            c.frustum_bottom, c.frustum_top = bottom, top
        for light in self._scene.lights[:self._scene.nlight]:
            if light.headlight:
                light.pos[:] = p
                light.dir[:] = R[:, 2]

    def _to_metric(self, buf: np.ndarray) -> np.ndarray:
        """OpenGL depth buffer (0 at near, 1 at far) → z in metres, 0 where nothing was drawn."""
        f, n = self.far, self.near
        z = (f * n) / (f - buf.astype(np.float64) * (f - n))
        z[buf >= 1.0 - 1e-7] = 0.0
        return z.astype(np.float32)

    def render(self, data: mujoco.MjData, T_model_cam: np.ndarray, depth: bool = False
               ) -> tuple[np.ndarray, np.ndarray | None]:
        """One colour pass: (rgb, z-depth in metres or None)."""
        return self.rgb_depth(data, T_model_cam, depth)

    def close(self) -> None:
        self.show()
        super().close()
