"""Offscreen MuJoCo rendering of the synthetic world: RGB + metric depth in one pass and a
segmentation pass (geom ids), for a named model camera.

Depth is z-depth along the optical axis in metres (MuJoCo's reversed-Z buffer converted
the same way as ``mujoco.Renderer``). Shadows and reflections are off: on the CPU
(llvmpipe) the shadow map dominates the frame time (DESIGN.md).
"""

from __future__ import annotations

import mujoco
import numpy as np


HIDDEN_GROUP = 5


def segment_ids(scene: mujoco.MjvScene, rgb: np.ndarray) -> np.ndarray:
    """Geom id per pixel (−1 = none) from a segmentation pass's id colours ``rgb``
    [H,W,3] (top row first) of ``scene``."""
    img = rgb.astype(np.int32)
    segid = img[..., 0] + img[..., 1] * 256 + img[..., 2] * 65536
    n = scene.ngeom
    lut = np.full(n + 1, -1, np.int32)
    for g in scene.geoms[:n]:
        if g.segid != -1 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
            lut[g.segid + 1] = g.objid
    return lut[np.clip(segid, 0, n)]


class FrameRenderer:
    """Renders (rgb uint8 [H,W,3], depth float32 [H,W] m) and geom-id maps [H,W] int32."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int,
                 shadows: bool = False, maxgeom: int = 2000):
        self.model = model
        self.width, self.height = width, height
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=maxgeom)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[HIDDEN_GROUP] = 0  # geoms moved there are not drawn (truth renders)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)
        extent = model.stat.extent
        self._near = np.float32(model.vis.map.znear * extent)
        self._far = np.float32(model.vis.map.zfar * extent)

    def _update(self, data: mujoco.MjData, camera) -> None:
        """Set up the scene for the view ``camera`` (here a model camera's name;
        engine.visual.pinhole.PinholeRenderer overrides it with a pose through K)."""
        self._cam.fixedcamid = self.model.camera(camera).id
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)

    def _to_metric(self, buf: np.ndarray) -> np.ndarray:
        f, n = self._far, self._near
        c = -(f + n) / (f - n)
        d = -(np.float32(2) * f * n) / (f - n)
        c = np.float32(-0.5) * c - np.float32(0.5)
        d = np.float32(-0.5) * d
        return (d / (buf.astype(np.float64) + c)).astype(np.float32)

    def rgb_depth(self, data: mujoco.MjData, camera: str, depth: bool = True):
        """One render pass; returns (rgb, depth_m or None)."""
        self._gl.make_current()
        self._update(data, camera)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._depth if depth else None, self._rect, self._ctx)
        rgb = np.flipud(self._rgb).copy()
        if not depth:
            return rgb, None
        return rgb, np.flipud(self._to_metric(self._depth)).copy()

    def geom_ids(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """Per-pixel geom id (−1 = background) from a segmentation pass."""
        self._gl.make_current()
        self._update(data, camera)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        return segment_ids(self._scene, np.flipud(self._rgb))

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
