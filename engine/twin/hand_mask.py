"""Arm/hand mask from hand keypoints (model-free), with a slot for SAM2.

:class:`KeypointHandMask` projects the 21 landmarks (world metres → camera via
``inv(T_world_cam)`` → pixels) and draws, per visible hand:
- every skeleton bone as a chain of thick line pieces whose radius is given in metres and
  converted to pixels at the piece's depth, r_px = fx · r_m / z;
- the palm polygon (wrist, thumb CMC, index/middle/ring/pinky MCP), filled;
- the forearm: from the wrist away from the fingers (direction wrist − middle MCP) over
  ``forearm_length_m`` (clipped in 3-D at z = 5 cm; drawing clips at the image border)
  with ``forearm_radius_m``.
It is then refined on depth: the skeleton's own depth is drawn into a z image with the
same pieces, and a pixel of a slightly enlarged drawing is kept where the measured depth
lies within ``depth_band_m`` of that skeleton depth (this removes table pixels beside
thin fingers and objects in front of the hand, and recovers skin outside the nominal
radii); pixels with no valid depth keep the nominal drawing. A morphological close/open
removes specks and pin holes (no GrabCut).
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from engine.config.models import TwinConfig
from engine.episode import LANDMARK_INDEX, CameraIntrinsics

from .errors import BackendUnavailable

_I = LANDMARK_INDEX
_FINGERS = [["wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip"]] + [
    ["wrist", f"{f}_mcp", f"{f}_pip", f"{f}_dip", f"{f}_tip"]
    for f in ("index", "middle", "ring", "pinky")]
_PALM = ["wrist", "thumb_cmc", "index_mcp", "middle_mcp", "ring_mcp", "pinky_mcp"]
_NEAR_M = 0.05


class HandMaskBackend(Protocol):
    """Per-frame arm/hand mask."""

    name: str

    def mask(self, rgb: np.ndarray, depth: np.ndarray | None,
             keypoints_cam: dict[int, np.ndarray], camera: CameraIntrinsics,
             T_world_cam: np.ndarray | None = None) -> np.ndarray:
        """bool [H, W]; ``keypoints_cam``: hand slot (0 left, 1 right) → [21, 3] landmarks
        in the camera frame (OpenCV), metres, for each hand tracked in this frame."""
        ...


class KeypointHandMask:
    """Projected skeleton with per-bone radii + forearm, refined on depth (module doc)."""

    name = "keypoints"

    def __init__(self, finger_radius_m: float = 0.010, palm_radius_m: float = 0.014,
                 forearm_radius_m: float = 0.034, forearm_length_m: float = 0.40,
                 depth_band_m: float = 0.15, grow: float = 1.5,
                 shoulder_offset_m: tuple[float, float, float] = (0.18, -0.05, -0.25)) -> None:
        self.finger_radius_m = finger_radius_m
        self.palm_radius_m = palm_radius_m
        self.forearm_radius_m = forearm_radius_m
        self.forearm_length_m = forearm_length_m
        self.depth_band_m = depth_band_m
        self.grow = grow
        #: shoulder prior relative to the head camera, metres, in a gravity-aligned frame:
        #: (lateral toward the hand's side, forward, up); mirrored for the left arm
        self.shoulder_offset_m = shoulder_offset_m
        #: world z of the table top (set by the twin after the plane fit); enables the
        #: depth-connected arm region, which extends the mask to the image border
        self.table_z_m: float | None = None
        self.arm_above_table_m = 0.015
        self._R_cam_world = np.eye(3)

    def _shoulder(self, side: float) -> np.ndarray:
        """Shoulder prior in the camera frame (uses the current frame's orientation)."""
        R = self._R_cam_world
        up = R @ np.array([0.0, 0.0, 1.0])  # world up in camera coordinates
        fwd = np.array([0.0, 0.0, 1.0]) - up * up[2]
        fwd /= max(np.linalg.norm(fwd), 1e-6)
        lat = np.cross(up, fwd) * -1.0  # camera-right, horizontal
        lat /= max(np.linalg.norm(lat), 1e-6)
        a, f, u = self.shoulder_offset_m
        return side * a * lat + f * fwd + u * up

    @classmethod
    def from_config(cls, cfg: TwinConfig) -> KeypointHandMask:
        return cls(cfg.finger_radius_m, cfg.palm_radius_m, cfg.forearm_radius_m,
                   cfg.forearm_length_m, cfg.mask_depth_band_m)

    def _pieces(self, kp: np.ndarray, slot: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """3-D capsule pieces (a, b, radius_m) of one hand (slot 0 left, 1 right), camera
        frame."""
        out = []
        for chain in _FINGERS:
            for j, (a, b) in enumerate(zip(chain[:-1], chain[1:])):
                r = self.palm_radius_m if j == 0 else self.finger_radius_m * (1 - 0.08 * j)
                out.append((kp[_I[a]], kp[_I[b]], r))
        for a, b in zip(_PALM[2:-1], _PALM[3:]):
            out.append((kp[_I[a]], kp[_I[b]], self.palm_radius_m))
        wrist = kp[_I["wrist"]]
        d = wrist - kp[_I["middle_mcp"]]
        n = np.linalg.norm(d)
        if n > 1e-6:
            # forearm: from the wrist away from the fingers, bent toward the egocentric
            # shoulder prior (the arm ends at the wearer's body, below/beside the camera)
            side = 1.0 if slot == 1 else -1.0  # right arm at +x of the camera
            shoulder = self._shoulder(side)
            to_sh = shoulder - wrist
            dirn = 0.5 * d / n + 0.5 * to_sh / max(np.linalg.norm(to_sh), 1e-6)
            dirn /= max(np.linalg.norm(dirn), 1e-6)
            elbow = wrist + dirn * self.forearm_length_m * 0.6
            out.append((wrist, elbow, self.forearm_radius_m))
            out.append((elbow, shoulder, self.forearm_radius_m * 1.25))
        return out

    def _draw(self, shape: tuple[int, int], pieces, kp_list, K: np.ndarray, scale: float,
              zimg: np.ndarray | None) -> np.ndarray:
        H, W = shape
        m = np.zeros((H, W), np.uint8)
        fx = K[0, 0]
        segs = []
        for a, b, r in pieces:
            for t0 in np.linspace(0.0, 1.0, 6)[:-1]:
                p, q = a + (b - a) * t0, a + (b - a) * (t0 + 0.2)
                if p[2] < _NEAR_M and q[2] < _NEAR_M:
                    continue
                if p[2] < _NEAR_M or q[2] < _NEAR_M:  # clip at the near plane
                    s = (_NEAR_M - p[2]) / (q[2] - p[2])
                    c = p + (q - p) * s
                    p, q = (c, q) if p[2] < _NEAR_M else (p, c)
                segs.append((p, q, r))
        segs.sort(key=lambda s: -0.5 * (s[0][2] + s[1][2]))  # far first: near overwrites z
        for p, q, r in segs:
            z = 0.5 * (p[2] + q[2])
            th = max(1, int(round(2 * scale * fx * r / z)))
            uv = np.array([p, q]) @ K.T
            uv = uv[:, :2] / uv[:, 2:3]
            if not np.all(np.abs(uv) < 1e5):
                continue
            pa, pb = (tuple(int(round(x)) for x in pt) for pt in uv)
            cv2.line(m, pa, pb, 1, th, cv2.LINE_8)
            if zimg is not None:
                cv2.line(zimg, pa, pb, float(z), th, cv2.LINE_8)
        for kp in kp_list:
            pts = kp[[_I[n] for n in _PALM]]
            if np.all(pts[:, 2] > _NEAR_M):
                uv = pts @ K.T
                uv = np.round(uv[:, :2] / uv[:, 2:3]).astype(np.int32)
                cv2.fillPoly(m, [uv], 1)
                if zimg is not None:
                    cv2.fillPoly(zimg, [uv], float(np.mean(pts[:, 2])), )
        return m.astype(bool)

    def mask(self, rgb: np.ndarray, depth: np.ndarray | None,
             keypoints_cam: dict[int, np.ndarray], camera: CameraIntrinsics,
             T_world_cam: np.ndarray | None = None) -> np.ndarray:
        """bool [H, W] arm/hand mask (see the class and module docs). ``T_world_cam``
        (z-up world) orients the shoulder prior; identity rotation when None."""
        self._R_cam_world = (np.eye(3) if T_world_cam is None
                             else np.asarray(T_world_cam)[:3, :3].T)
        H, W = camera.height, camera.width
        pieces = [pc for sl, kp in keypoints_cam.items() for pc in self._pieces(kp, sl)]
        kps = list(keypoints_cam.values())
        core = self._draw((H, W), pieces, kps, camera.K, 1.0, None)
        if depth is None:
            return core
        zimg = np.zeros((H, W), np.float32)
        big = self._draw((H, W), pieces, kps, camera.K, self.grow, zimg)
        valid = depth > 0
        ok = big & valid & (np.abs(depth - zimg) < self.depth_band_m)
        out = ok | (core & ~valid)
        if self.table_z_m is not None and T_world_cam is not None:
            out |= self._arm_region(depth, camera, np.asarray(T_world_cam), keypoints_cam)
        k = np.ones((3, 3), np.uint8)
        out8 = cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_CLOSE, k)
        out8 = cv2.morphologyEx(out8, cv2.MORPH_OPEN, k)
        return out8.astype(bool)

    def _arm_region(self, depth: np.ndarray, camera: CameraIntrinsics,
                    T_world_cam: np.ndarray, keypoints_cam: dict[int, np.ndarray]
                    ) -> np.ndarray:
        """Depth-connected pixels above the table (world z > table + ``arm_above_table_m``)
        on the arm's side of the wrist (behind the plane through the wrist normal to the
        wrist→middle-MCP axis), in the connected component(s) touching the wrist."""
        H, W = depth.shape
        vv, uu = np.mgrid[0:H, 0:W]
        pc = camera.unproject(np.stack([uu, vv], -1).astype(np.float64), depth)
        zw = pc @ T_world_cam[2, :3] + T_world_cam[2, 3]
        valid = depth > 0
        above = valid & (zw > self.table_z_m + self.arm_above_table_m)
        # cut at depth discontinuities (> 3 cm + 3 % between neighbours)
        dz = np.zeros((H, W), bool)
        tol = 0.03 + 0.03 * depth
        dz[:, 1:] |= np.abs(np.diff(depth, axis=1)) > tol[:, 1:]
        dz[1:, :] |= np.abs(np.diff(depth, axis=0)) > tol[1:, :]
        out = np.zeros((H, W), bool)
        for kp in keypoints_cam.values():
            wrist = kp[_I["wrist"]]
            axis = kp[_I["middle_mcp"]] - wrist
            n = np.linalg.norm(axis)
            if n < 1e-6 or wrist[2] <= _NEAR_M:
                continue
            axis /= n
            behind = ((pc - wrist) @ axis) < 0.01
            cand = (above & behind & ~dz).astype(np.uint8)
            num, lab = cv2.connectedComponents(cand, connectivity=4)
            seed = cand.astype(bool) & (np.linalg.norm(pc - wrist, axis=-1) < 0.05)
            ids = np.unique(lab[seed])
            ids = ids[ids > 0]
            if ids.size:
                out |= np.isin(lab, ids)
        return out


class SAM2Masks:
    """Slot for SAM2 video segmentation prompted by the projected keypoints (paper).

    To plug it in: ``pip install sam2`` (github.com/facebookresearch/sam2) with torch,
    supply a checkpoint (e.g. ``sam2.1_hiera_large.pt``) and its config, and implement
    ``mask`` by prompting the video predictor with the projected landmarks as positive
    points. Nothing is downloaded here."""

    name = "sam2"

    def __init__(self, checkpoint: str | None = None) -> None:
        self.checkpoint = checkpoint

    def mask(self, rgb, depth, keypoints_cam, camera, T_world_cam=None):  # noqa: D102
        raise BackendUnavailable(
            "hand mask backend 'sam2' needs the sam2 package, torch and a SAM2 checkpoint; "
            "none is installed here — use twin.hand_mask_backend=keypoints")


def hand_mask_backend(cfg: TwinConfig) -> HandMaskBackend:
    """The backend ``cfg.hand_mask_backend`` selects."""
    if cfg.hand_mask_backend == "sam2":
        return SAM2Masks()
    return KeypointHandMask.from_config(cfg)
