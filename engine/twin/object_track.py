"""Task-object 6-D tracking from mesh + depth + mask (model-free ICP), FoundationPose slot.

Frames: the mesh is in the object frame (metres); depth points are back-projected in the
camera frame and moved to the world with ``T_world_cam``; poses are ``T_world_obj``.

:class:`ICPTracker`:
- **initialisation** (frame 0, or after a loss): the object's depth points are the
  back-projected pixels around the prompt point (or the last position), closer than the
  mesh's bounding radius to the seed in 3-D, above the table plane and outside the hand
  mask; hypotheses = the mesh upright on the table at the points' centroid with
  ``yaw_hypotheses`` yaws; each is refined by ICP and the lowest residual wins;
- **tracking**: the object mask = depth pixels within ``gate_m`` of the predicted mesh
  surface (previous pose), minus the hand mask and the table plane; point-to-plane ICP
  (data → model: a KD-tree on dense mesh surface samples in the object frame, built once)
  refines the pose; fewer than ``min_points`` points = occluded (pose held), an RMS
  residual above ``max_residual_m`` triggers re-initialisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.ndimage import binary_dilation as ndi_dilate
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from engine.episode import CameraIntrinsics

from .errors import BackendUnavailable, TwinError


def check_mesh(mesh: trimesh.Trimesh, path: str | Path) -> None:
    """TwinError naming ``path`` unless the mesh is a non-empty watertight surface."""
    if len(mesh.faces) == 0:
        raise TwinError(f"{path}: mesh has no faces")
    if not mesh.is_watertight:
        raise TwinError(f"{path}: mesh is not watertight (the tracker samples a closed "
                        "surface); repair it, e.g. trimesh's fill_holes")


def backproject(depth: np.ndarray, camera: CameraIntrinsics, T_world_cam: np.ndarray,
                mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points [M, 3] (metres) of the valid depth pixels in ``mask`` and their
    (v, u) pixel indices [M, 2]."""
    vv, uu = np.nonzero(mask & (depth > 0))
    pc = camera.unproject(np.stack([uu, vv], -1).astype(np.float64), depth[vv, uu])
    return pc @ T_world_cam[:3, :3].T + T_world_cam[:3, 3], np.stack([vv, uu], -1)


@dataclass
class ICPTracker:
    """Frame-to-frame point-to-plane ICP tracker of one rigid object (module doc)."""

    mesh: trimesh.Trimesh
    gate_m: float = 0.03
    max_residual_m: float = 0.006
    min_points: int = 40
    iterations: int = 20
    yaw_hypotheses: int = 12
    samples: int = 4000
    init_gate_m: float = 0.06
    free_space_m: float = 0.015
    table_z_m: float | None = None
    pose: np.ndarray | None = None
    lost: bool = True

    def __post_init__(self) -> None:
        pts, fid = trimesh.sample.sample_surface_even(self.mesh, self.samples, seed=0)
        if len(pts) < self.samples // 2:
            pts, fid = trimesh.sample.sample_surface(self.mesh, self.samples, seed=0)
        self.model = np.asarray(pts, np.float64)
        self.normals = np.asarray(self.mesh.face_normals[fid], np.float64)
        self.tree = cKDTree(self.model)
        self.radius = float(np.linalg.norm(self.mesh.extents) / 2)
        self.base_z = float(self.mesh.bounds[0, 2])
        self.centre_xy = self.mesh.bounds.mean(0)[:2]
        # where on the mesh the observed points' centre may lie: the box centre, and
        # (elongated meshes) a third of the way to either end of the longest axis — a
        # partial segment (a hammer's head alone) sits far from the mesh's centre
        centre = self.mesh.bounds.mean(0)
        ext = self.mesh.extents
        k = int(np.argmax(ext))
        self.anchors = [centre]
        if ext[k] > 2.0 * np.median(ext):
            for sgn in (-1.0, 1.0):
                a = centre.copy()
                a[k] += sgn * ext[k] / 3
                self.anchors.append(a)
        self._rms_hist: list[float] = []
        self.colour_bins: np.ndarray | None = None

    # -------------------------------------------------------------------- ICP
    def score(self, T: np.ndarray, pts_w: np.ndarray, tau_m: float = 0.01) -> float:
        """Truncated RMS distance (metres) of all points to the mesh at T: each point
        contributes min(d, tau_m), so fits that explain fewer points score worse."""
        Ti = np.linalg.inv(T)
        d, _ = self.tree.query(pts_w @ Ti[:3, :3].T + Ti[:3, 3])
        return float(np.sqrt(np.mean(np.minimum(d, tau_m) ** 2)))

    def icp(self, T: np.ndarray, pts_w: np.ndarray, iterations: int | None = None,
            gate_m: float | None = None) -> tuple[np.ndarray, float, int]:
        """Refine T_world_obj on world points; returns (T, truncated RMS score m (see
        :meth:`score`), inliers)."""
        T = T.copy()
        n_in = 0
        gate = gate_m or self.gate_m
        for it in range(iterations or self.iterations):
            Ti = np.linalg.inv(T)
            p = pts_w @ Ti[:3, :3].T + Ti[:3, 3]  # object frame
            d, j = self.tree.query(p, distance_upper_bound=gate)
            ok = np.isfinite(d)
            n_in = int(ok.sum())
            if n_in < 6:
                return T, np.inf, n_in
            p, q, n = p[ok], self.model[j[ok]], self.normals[j[ok]]
            r = np.sum((p - q) * n, 1)
            A = np.concatenate([np.cross(p, n), n], 1)  # d(residual)/d(omega, t) of p
            x = np.linalg.lstsq(A.T @ A + 1e-6 * np.eye(6), -A.T @ r, rcond=None)[0]
            dT = np.eye(4)
            dT[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
            dT[:3, 3] = x[3:]
            # p' = dT p in the object frame ≡ the object moves by dT^-1
            T = T @ np.linalg.inv(dT)
            gate = max(0.008, gate * 0.7)
            if np.linalg.norm(x) < 1e-5:
                break
        return T, self.score(T, pts_w), n_in

    def render_residual(self, T: np.ndarray, view: tuple) -> float:
        """Render-and-compare score (metres) of T_world_obj: over the mesh's camera-facing,
        in-image surface samples, the mean of min(|z_observed − z_sample|, ``free_space_m``);
        samples behind something nearer (an occluder) or under the ``ignore`` mask are
        left out, so a sample the camera sees *through* (a hammer's head placed where the
        image shows table) costs the full ``free_space_m``. ``view`` = (depth, camera,
        T_world_cam, ignore mask | None)."""
        depth, camera, T_world_cam, ignore = view
        tau = self.free_space_m
        T_cam_obj = np.linalg.inv(T_world_cam) @ T
        p = self.model @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        n = self.normals @ T_cam_obj[:3, :3].T
        front = (np.sum(n * p, 1) < 0) & (p[:, 2] > 0.05)
        if not front.any():
            return tau
        uv = camera.project(p[front])
        H, W = depth.shape
        u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        if not inside.any():
            return tau
        u, v, z = u[inside].astype(int), v[inside].astype(int), p[front][inside, 2]
        r = depth[v, u] - z
        ok = (depth[v, u] > 0) & (r > -tau)
        if ignore is not None:
            ok &= ~ignore[v, u]
        if not ok.any():
            return 0.0
        return float(np.mean(np.minimum(np.abs(r[ok]), tau)))

    def initialise(self, pts_w: np.ndarray, T_hint: np.ndarray | None = None,
                   on_table: bool = False, view: tuple | None = None,
                   score_pts: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """Best ICP fit over hypotheses: ``yaw_hypotheses`` upright yaws with the mesh's
        bounding-box centre at the points' median (``on_table``: and also with its base on
        the table plane), the hint's rotation at that centre, and the hint itself; the
        lowest truncated score (:meth:`score`) wins — with ``view`` plus the render-and-
        compare score (:meth:`render_residual`), which rejects fits that explain a partial
        segment (a hammer's head alone) with the object lying the wrong way round.
        Returns (T, its point score, its total score)."""
        c = np.median(pts_w, 0)
        cands = []
        for yaw in np.linspace(0, 2 * np.pi, self.yaw_hypotheses, endpoint=False):
            cands.append(Rotation.from_euler("z", yaw).as_matrix())
        if T_hint is not None:
            cands.append(T_hint[:3, :3])
        best = (None, np.inf, 0)
        starts = []
        for R in cands:
            for anchor in self.anchors:
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = c - R @ anchor
                starts.append(T)
                if on_table and self.table_z_m is not None:  # also: resting on the table
                    T = T.copy()
                    T[2, 3] = self.table_z_m - self.base_z
                    starts.append(T)
        if T_hint is not None:
            starts.append(np.asarray(T_hint, np.float64))
        best_total = np.inf
        for T in starts:
            T, rms, n = self.icp(T, pts_w, self.iterations * 2, self.init_gate_m)
            if n < self.min_points or not np.isfinite(rms):
                continue
            total = rms if score_pts is None else self.score(T, score_pts)
            if view is not None:
                total += self.render_residual(T, view)
            if total < best_total:
                best, best_total = (T, rms, n), total
        if best[0] is None:
            return np.eye(4), np.inf, np.inf
        return best[0], best[1], best_total

    # -------------------------------------------------------------- per frame
    def _candidates(self, depth, camera, T_world_cam, hand_mask, seed_w, radius):
        free = ~hand_mask if hand_mask is not None else np.ones(depth.shape, bool)
        pts, _ = backproject(depth, camera, T_world_cam, free)
        keep = np.linalg.norm(pts - seed_w, axis=1) < radius
        if self.table_z_m is not None:
            keep &= pts[:, 2] > self.table_z_m + 0.004
        return pts[keep]

    def start(self, depth, camera, T_world_cam, hand_mask, prompt_uv=None,
              pose: np.ndarray | None = None, rgb: np.ndarray | None = None) -> None:
        """Frame-0 initialisation from a given pose or from the prompt pixel. With ``rgb``
        the object's pixels are first segmented by a colour flood fill from the prompt
        pixel (a model-free stand-in for a SAM2 prompt), which removes clutter such as
        the holder an object rests in."""
        if pose is not None:
            self.pose, self.lost = np.asarray(pose, np.float64), False
            return
        if prompt_uv is None:
            raise TwinError("no prompt point and no initial pose for the task object")
        u, v = (int(round(x)) for x in prompt_uv)
        H, W = depth.shape
        win = depth[max(0, v - 3):v + 4, max(0, u - 3):u + 4]
        zs = win[win > 0]
        if zs.size == 0:
            self.lost = True
            return
        seed_c = camera.unproject(np.array([u, v], float), float(np.median(zs)))
        seed_w = T_world_cam[:3, :3] @ seed_c + T_world_cam[:3, 3]
        view = (depth, camera, T_world_cam, hand_mask)
        seg = self._segment(rgb, depth, camera, T_world_cam, (u, v)) if rgb is not None else None
        if seg is None:
            pts = self._candidates(depth, camera, T_world_cam, hand_mask, seed_w,
                                   self.radius * 2)
            if len(pts) < self.min_points:
                self.lost = True
                return
            T, rms, _ = self.initialise(pts, on_table=True, view=view)
        else:
            # hypotheses from the colour segment (all object, maybe only part of it) and
            # from it grown over the table (all of the object, maybe clutter too), judged
            # on the colour segment's points plus the render-and-compare score
            hand = hand_mask if hand_mask is not None else False
            col = self._candidates(depth, camera, T_world_cam, ~seg | hand, seed_w,
                                   self.radius * 2)
            if len(col) < self.min_points:
                self.lost = True
                return
            best = self.initialise(col, on_table=True, view=view)
            grown = self._grow_above_table(depth, camera, T_world_cam, seg)
            if grown is not None:
                pts = self._candidates(depth, camera, T_world_cam, ~grown | hand, seed_w,
                                       self.radius * 2)
                if len(pts) >= self.min_points:
                    alt = self.initialise(pts, on_table=True, view=view, score_pts=col)
                    if alt[2] < best[2]:
                        best = alt
            T, rms, _ = best
        self.pose, self.lost = T, not np.isfinite(rms)
        if rgb is not None and np.isfinite(rms):
            self._learn_colours(rgb, depth, camera, T_world_cam, hand_mask)

    def _segment(self, rgb, depth, camera, T_world_cam, seed_uv,
                 tolerances=(14, 20, 26)) -> np.ndarray | None:
        """The prompt's colour flood fill, with the loosest colour tolerance whose region
        still fits the object (3-D extent <= 1.2 × the mesh diagonal): shading splits an
        object into patches (a hammer's head from its handle) at a tight tolerance, and a
        loose one leaks into the table — the mesh's size tells them apart."""
        best = None
        for tol in tolerances:
            seg = flood_segment(rgb, depth, seed_uv, colour_tol=tol)
            if seg.sum() < self.min_points:
                continue
            pts, _ = backproject(depth, camera, T_world_cam, seg)
            if len(pts) and np.linalg.norm(np.ptp(pts, axis=0)) > 2.4 * self.radius:
                break
            best = seg
        return best

    def _grow_above_table(self, depth, camera, T_world_cam, seg,
                          depth_jump_m: float = 0.02) -> np.ndarray | None:
        """A colour segment smaller than the mesh (a hammer's metal head without its
        wooden handle) grown to the pixels above the table plane that connect to it
        without a depth jump; None when the segment already spans the mesh or there is no
        table plane."""
        if self.table_z_m is None:
            return None
        pts, _ = backproject(depth, camera, T_world_cam, seg)
        if not len(pts) or np.linalg.norm(np.ptp(pts, axis=0)) >= 1.6 * self.radius:
            return None
        H, W = depth.shape
        vv, uu = np.mgrid[0:H, 0:W]
        pc = camera.unproject(np.stack([uu, vv], -1).astype(np.float64), depth)
        zw = pc @ T_world_cam[2, :3] + T_world_cam[2, 3]
        above = (depth > 0) & (zw > self.table_z_m + 0.004)
        jump = depth_jumps(depth, depth_jump_m)
        n, lab = cv2.connectedComponents((above & ~jump).astype(np.uint8), connectivity=4)
        keep = np.unique(lab[seg & above])
        keep = keep[keep > 0]
        if not len(keep):
            return None
        return np.isin(lab, keep) | seg

    @staticmethod
    def _bins(rgb_px: np.ndarray) -> np.ndarray:
        q = (rgb_px.astype(np.int32) >> 4)  # 16 levels per channel
        return q[..., 0] * 256 + q[..., 1] * 16 + q[..., 2]

    def _learn_colours(self, rgb, depth, camera, T_world_cam, hand_mask) -> None:
        """Colour model: the 16³-bin RGB histogram of pixels within 5 mm of the fitted
        mesh (dilated by one bin), used to drop clutter that touches the object."""
        free = ~hand_mask if hand_mask is not None else np.ones(depth.shape, bool)
        pts, vu = backproject(depth, camera, T_world_cam, free)
        Ti = np.linalg.inv(self.pose)
        d, _ = self.tree.query(pts @ Ti[:3, :3].T + Ti[:3, 3], distance_upper_bound=0.005)
        px = rgb[vu[np.isfinite(d), 0], vu[np.isfinite(d), 1]]
        if len(px) < self.min_points:
            return
        h = np.zeros((16, 16, 16), bool)
        q = px.astype(np.int32) >> 4
        h[q[:, 0], q[:, 1], q[:, 2]] = True
        h = ndi_dilate(h)
        self.colour_bins = h.ravel()

    def step(self, depth, camera, T_world_cam, hand_mask, rgb: np.ndarray | None = None
             ) -> dict:
        """Track one frame; returns {visible, points, rms_m, reinit}."""
        if self.pose is None:
            return dict(visible=False, points=0, rms_m=float("nan"), reinit=False)
        free = ~hand_mask if hand_mask is not None else np.ones(depth.shape, bool)
        pts, vu = backproject(depth, camera, T_world_cam, free)
        Ti = np.linalg.inv(self.pose)
        d, _ = self.tree.query(pts @ Ti[:3, :3].T + Ti[:3, 3], distance_upper_bound=self.gate_m)
        near = np.isfinite(d)
        if rgb is not None and self.colour_bins is not None:
            near &= self.colour_bins[self._bins(rgb[vu[:, 0], vu[:, 1]])]
        if self.table_z_m is not None:
            near &= pts[:, 2] > self.table_z_m + 0.004
        obj = pts[near]
        if len(obj) < self.min_points:
            return dict(visible=False, points=int(len(obj)), rms_m=float("nan"), reinit=False)
        T, rms, n = self.icp(self.pose, obj)
        reinit = False
        # re-initialise on a poor fit: above the absolute bound, or well above this
        # track's typical residual (a slide into a wrong local minimum)
        typical = float(np.median(self._rms_hist)) if self._rms_hist else rms
        bound = min(self.max_residual_m, max(0.002, 1.6 * typical))
        if not (rms <= bound) or n < self.min_points:
            T2, rms2, _ = self.initialise(obj, T_hint=self.pose)
            reinit = True
            if rms2 < rms:
                T, rms = T2, rms2
        if np.isfinite(rms) and rms <= self.max_residual_m:
            self._rms_hist = (self._rms_hist + [rms])[-30:]
        if np.isfinite(rms):
            self.pose = T
        return dict(visible=bool(np.isfinite(rms)), points=int(n), rms_m=float(rms),
                    reinit=reinit)


def depth_jumps(depth: np.ndarray, jump_m: float) -> np.ndarray:
    """bool [H, W]: pixels whose depth differs from the left or upper neighbour's by more
    than ``jump_m`` metres (the walls between surfaces)."""
    jump = np.zeros(depth.shape, bool)
    jump[:, 1:] |= np.abs(np.diff(depth, axis=1)) > jump_m
    jump[1:, :] |= np.abs(np.diff(depth, axis=0)) > jump_m
    return jump


def flood_segment(rgb: np.ndarray, depth: np.ndarray, seed_uv: tuple[int, int],
                  colour_tol: int = 14, depth_jump_m: float = 0.02) -> np.ndarray:
    """bool [H, W]: pixels reachable from ``seed_uv`` through neighbours of similar
    colour (floating range ``colour_tol`` per channel) that do not cross a depth
    discontinuity (> ``depth_jump_m`` between neighbours)."""
    H, W = depth.shape
    wall = np.zeros((H + 2, W + 2), np.uint8)
    dz = depth_jumps(depth, depth_jump_m)
    wall[1:-1, 1:-1] = dz | (depth <= 0)
    img = np.ascontiguousarray(rgb)
    u, v = seed_uv
    if wall[v + 1, u + 1]:
        wall[v + 1, u + 1] = 0
    tol = (colour_tol,) * 3
    cv2.floodFill(img.copy(), wall, (u, v), (0, 0, 0), tol, tol,
                  4 | cv2.FLOODFILL_MASK_ONLY | (2 << 8))
    return wall[1:-1, 1:-1] == 2


class FoundationPoseTracker:
    """Slot for FoundationPose (model-based 6-D pose estimation and tracking; paper).

    To plug it in: install FoundationPose (github.com/NVlabs/FoundationPose) with its
    CUDA extensions, supply its refiner/scorer checkpoints, and implement ``start`` /
    ``step`` with the same signatures as :class:`ICPTracker` (mesh, K, RGB-D, mask →
    ``T_world_obj``). Nothing is downloaded here."""

    def __init__(self, mesh: trimesh.Trimesh, checkpoint_dir: str | None = None, **_: object):
        raise BackendUnavailable(
            "object tracker 'foundation_pose' needs the FoundationPose package, its CUDA "
            "extensions and weights; none is installed here — use twin.object_tracker=icp")


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray,
                       symmetry: str = "none") -> float:
    """Geodesic rotation error (degrees). ``symmetry="z"``: the object is rotationally
    symmetric about its z axis (bottles), so only the z axes are compared;
    ``"z4"``: 4-fold about z (cubes, square boxes)."""
    if symmetry == "z":
        c = float(np.clip(R_est[:, 2] @ R_true[:, 2], -1, 1))
        return float(np.degrees(np.arccos(c)))
    best = np.inf
    for k in range(4 if symmetry == "z4" else 1):
        S = Rotation.from_euler("z", k * np.pi / 2).as_matrix()
        Rd = R_true.T @ R_est @ S
        c = np.clip((np.trace(Rd) - 1) / 2, -1, 1)
        best = min(best, float(np.degrees(np.arccos(c))))
    return best


def mesh_symmetry(mesh: trimesh.Trimesh, tol_frac: float = 0.01) -> str:
    """``"z"`` when the mesh is invariant (mean nearest-sample distance below ``tol_frac``
    of its diagonal) under rotations about its z axis by 30°/45°/100°; ``"z4"`` when only
    under 90°; else ``"none"``."""
    pts, _ = trimesh.sample.sample_surface(mesh, 2000, seed=1)
    tree = cKDTree(pts)
    tol = tol_frac * float(np.linalg.norm(mesh.extents))

    def inv(a: float) -> bool:
        R = Rotation.from_euler("z", a, degrees=True).as_matrix()
        return float(np.mean(tree.query(pts @ R.T)[0])) < tol

    if all(inv(a) for a in (30, 45, 100)):
        return "z"
    if inv(90) and inv(180):
        return "z4"
    return "none"
