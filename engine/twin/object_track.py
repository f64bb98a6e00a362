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
from .symmetry import detect_symmetry, rotation_angle_sym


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
    # frames without a confident fit before a global re-acquisition is tried
    reacquire_after: int = 3
    # constant-velocity prior: velocity kept per frame while the object is not seen
    motion_damping: float = 0.7
    # initialisation: hypotheses kept after the coarse ICP pass and refined fully
    init_keep: int = 6
    # tracking: pixels this close to the hand mask are not object points
    hand_margin_px: int = 3
    # a fit moves the pose only at this confidence or above; below, the motion prior
    # stands (smeared stereo depth beside the hand pulls ICP a little every frame)
    accept_confidence: float = 0.5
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
        # 180-degree flips about the mesh's principal axes (object frame): a partial or
        # symmetric-looking segment fits a flipped object almost as well as the right one
        # (about the model's centroid); a flip the mesh is invariant under (a hammer about
        # its handle) is the same pose and is left out
        mu = self.model.mean(0)
        axes = np.linalg.eigh(np.cov((self.model - mu).T))[1].T
        tol = 0.01 * 2 * self.radius
        self.flips = [np.eye(4)]
        for a in axes:
            F = np.eye(4)
            F[:3, :3] = Rotation.from_rotvec(np.pi * a).as_matrix()
            F[:3, 3] = mu - F[:3, :3] @ mu
            moved = self.model @ F[:3, :3].T + F[:3, 3]
            if float(np.mean(self.tree.query(moved)[0])) > tol:
                self.flips.append(F)
        self._rms_hist: list[float] = []
        self.colour_bins: np.ndarray | None = None
        self._velocity: tuple[np.ndarray, np.ndarray] | None = None  # (dp m, rotvec rad)
        self._unseen = 0  # frames since the last confident fit
        self._through = 0.0  # set by visibility()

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
        """Best ICP fit over hypotheses: ``yaw_hypotheses`` upright yaws, each also turned
        by 180° about each principal axis of the mesh (:attr:`flips`), with each anchor
        (:attr:`anchors`) at the points' median (``on_table``: and also with its base on the
        table plane), plus the hint's rotation and its flips at that centre and the hint
        itself. Every start gets a short ICP on at most 300 of the points; the
        ``init_keep`` best (truncated score, :meth:`score`, on ``score_pts`` or the points,
        plus with ``view`` the render-and-compare score, :meth:`render_residual`, which
        rejects fits that explain a partial segment with the object the wrong way round)
        are refined on all points and the lowest total wins. Returns (T, its point score,
        its total score)."""
        c = np.median(pts_w, 0)
        cands = []
        for yaw in np.linspace(0, 2 * np.pi, self.yaw_hypotheses, endpoint=False):
            Rz = np.eye(4)
            Rz[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
            cands += [Rz @ F for F in self.flips]
        if T_hint is not None:
            cands += [np.asarray(T_hint, np.float64) @ F for F in self.flips]
        starts = []
        for G in cands:
            R = G[:3, :3]
            for anchor in self.anchors:
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = c - R @ anchor
                starts.append(T)
                if on_table and self.table_z_m is not None:  # also: resting on the table
                    T = T.copy()
                    T[2, 3] = self.table_z_m - float((self.model @ R[2]).min())
                    starts.append(T)
        if T_hint is not None:  # the hint and its flips in place
            starts += [np.asarray(T_hint, np.float64) @ F for F in self.flips]
        sub = pts_w if len(pts_w) <= 300 else pts_w[np.linspace(0, len(pts_w) - 1, 300)
                                                    .astype(int)]
        ref = pts_w if score_pts is None else score_pts
        need = min(self.min_points, len(sub))

        def total(T: np.ndarray) -> float:
            t = self.score(T, ref)
            return t + self.render_residual(T, view) if view is not None else t

        coarse = []
        for T in starts:
            T, rms, n = self.icp(T, sub, 8, self.init_gate_m)
            if n >= need and np.isfinite(rms) and not self._below_table(T):
                coarse.append((total(T), len(coarse), T))
        coarse.sort(key=lambda x: x[:2])
        best, best_total = (None, np.inf, 0), np.inf
        for _, _, T in coarse[:self.init_keep]:
            T, rms, n = self.icp(T, pts_w, self.iterations * 2, self.init_gate_m / 2)
            if n < self.min_points or not np.isfinite(rms) or self._below_table(T):
                continue
            t = total(T)
            if t < best_total:
                best, best_total = (T, rms, n), t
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
        self._velocity, self._unseen = None, 0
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
        mesh and 1 cm above the table (dilated by one bin), used to drop clutter that
        touches the object and to find it again (:meth:`_reacquire`)."""
        free = ~hand_mask if hand_mask is not None else np.ones(depth.shape, bool)
        pts, vu = backproject(depth, camera, T_world_cam, free)
        Ti = np.linalg.inv(self.pose)
        d, _ = self.tree.query(pts @ Ti[:3, :3].T + Ti[:3, 3], distance_upper_bound=0.005)
        ok = np.isfinite(d)
        if self.table_z_m is not None:  # not the table where the object stands on it
            ok &= pts[:, 2] > self.table_z_m + 0.01
        px = rgb[vu[ok, 0], vu[ok, 1]]
        if len(px) < self.min_points:
            return
        h = np.zeros((16, 16, 16), bool)
        q = px.astype(np.int32) >> 4
        h[q[:, 0], q[:, 1], q[:, 2]] = True
        h = ndi_dilate(h)
        self.colour_bins = h.ravel()

    def visibility(self, T: np.ndarray, view: tuple, tau_m: float = 0.01
                   ) -> tuple[float, float]:
        """(seen, consistent) of T_world_obj in ``view`` = (depth, camera, T_world_cam,
        hand mask | None): over the mesh's camera-facing, in-image surface samples,
        ``seen`` = the fraction whose observed depth is within ``tau_m`` of the sample (a
        sample under the hand mask or behind a nearer surface is not seen: occlusion lowers
        it); ``consistent`` = the same fraction among the samples not hidden by the hand or
        a nearer surface (a wrong pose that the camera sees through lowers it). Sets
        ``_through``: the fraction of those the camera sees *through* (the object is not
        there any more)."""
        depth, camera, T_world_cam, hand = view
        T_cam_obj = np.linalg.inv(T_world_cam) @ T
        p = self.model @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        n = self.normals @ T_cam_obj[:3, :3].T
        front = (np.sum(n * p, 1) < 0) & (p[:, 2] > 0.05)
        self._through = 0.0
        if not front.any():
            return 0.0, 0.0
        uv = camera.project(p[front])
        H, W = depth.shape
        u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        if not inside.any():
            return 0.0, 0.0
        u, v, z = u[inside].astype(int), v[inside].astype(int), p[front][inside, 2]
        dz = depth[v, u]
        r = dz - z
        seen = (dz > 0) & (np.abs(r) <= tau_m)
        hidden = (dz > 0) & (r < -tau_m)  # something nearer (or the pose is wrong)
        if hand is not None:
            hidden |= hand[v, u]
            seen &= ~hand[v, u]
        free = (dz > 0) & ~hidden
        cons = float(seen.sum() / free.sum()) if free.any() else 0.0
        self._through = float(((dz > 0) & (r > tau_m) & ~hidden).sum() / max(1, free.sum()))
        return float(seen.mean()), cons

    def confidence(self, T: np.ndarray, rms_m: float, view: tuple) -> float:
        """Per-frame confidence in [0, 1] of a fit: support (seen surface fraction,
        :meth:`visibility`, full at >= 0.4 of the camera-facing samples) × agreement
        (consistent fraction) × residual term (1 up to a truncated RMS of
        ``max_residual_m``, 0 at 1.5 × that); 0 for a pose that sinks into the table."""
        if not np.isfinite(rms_m) or self._below_table(T):
            return 0.0
        seen, cons = self.visibility(T, view)
        support = min(1.0, seen / 0.4)
        hi = self.max_residual_m
        res = float(np.clip((1.5 * hi - rms_m) / (0.5 * hi), 0.0, 1.0))
        return float(support * cons * res)

    def _below_table(self, T: np.ndarray, tol_m: float = 0.01) -> bool:
        """The mesh at T reaches more than ``tol_m`` below the table plane (a fit of the
        table top, not of the object)."""
        if self.table_z_m is None:
            return False
        return float((self.model @ T[2, :3]).min() + T[2, 3]) < self.table_z_m - tol_m

    def _predicted(self) -> np.ndarray:
        """The motion model's pose for this frame: the last pose advanced by the damped
        constant velocity (world frame), or the last pose."""
        T = self.pose.copy()
        if self._velocity is None:
            return T
        k = self.motion_damping ** (self._unseen + 1)
        dp, w = self._velocity
        R = Rotation.from_rotvec(k * w).as_matrix()
        T[:3, :3] = R @ T[:3, :3]
        T[:3, 3] = T[:3, 3] + k * dp
        return T

    def _object_points(self, depth, camera, T_world_cam, hand_mask, rgb, T) -> np.ndarray:
        """World points of the depth pixels within ``gate_m`` of the mesh at T, outside
        the hand mask grown by ``hand_margin_px`` (estimated masks miss the hand's
        rim), above the table and (with a colour model) of the object's colours."""
        free = np.ones(depth.shape, bool) if hand_mask is None else ~cv2.dilate(
            hand_mask.astype(np.uint8), np.ones((2 * self.hand_margin_px + 1,) * 2,
                                                np.uint8)).astype(bool)
        pts, vu = backproject(depth, camera, T_world_cam, free)
        Ti = np.linalg.inv(T)
        d, _ = self.tree.query(pts @ Ti[:3, :3].T + Ti[:3, 3], distance_upper_bound=self.gate_m)
        near = np.isfinite(d)
        if rgb is not None and self.colour_bins is not None:
            near &= self.colour_bins[self._bins(rgb[vu[:, 0], vu[:, 1]])]
        if self.table_z_m is not None:
            near &= pts[:, 2] > self.table_z_m + 0.004
        return pts[near]

    def _reacquire(self, depth, camera, T_world_cam, hand_mask, rgb, T_prior,
                   search_m: float = 0.35) -> tuple[np.ndarray, float, float] | None:
        """Global re-initialisation: the pixels of the object's colours (colour model)
        above the table, outside the hand mask, within ``search_m`` of the prior's
        position, split into image-connected segments; the full hypothesis set
        (:meth:`initialise`, the prior as hint) on each of the three largest; the best
        by total score. None without a colour model or a segment."""
        if self.colour_bins is None or rgb is None:
            return None
        H, W = depth.shape
        free = ~hand_mask if hand_mask is not None else np.ones(depth.shape, bool)
        pts, vu = backproject(depth, camera, T_world_cam, free)
        keep = self.colour_bins[self._bins(rgb[vu[:, 0], vu[:, 1]])]
        keep &= np.linalg.norm(pts - T_prior[:3, 3], axis=1) < search_m + self.radius
        if self.table_z_m is not None:  # clear of the table top's stereo noise
            keep &= pts[:, 2] > self.table_z_m + 0.01
        if keep.sum() < self.min_points:
            return None
        img = np.zeros((H, W), np.uint8)
        img[vu[keep, 0], vu[keep, 1]] = 1
        img = cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(img, connectivity=8)
        order = np.argsort(-stats[1:, cv2.CC_STAT_AREA])[:3] + 1
        view = (depth, camera, T_world_cam, hand_mask)
        best = None
        lab_px = lab[vu[:, 0], vu[:, 1]]
        for k in order:
            seg = pts[keep & (lab_px == k)]
            if len(seg) < self.min_points:
                continue
            r = self.initialise(seg, T_hint=T_prior, on_table=True, view=view)
            if np.isfinite(r[1]) and (best is None or r[2] < best[2]):
                best = r
        return best

    def step(self, depth, camera, T_world_cam, hand_mask, rgb: np.ndarray | None = None,
             fallback: np.ndarray | None = None) -> dict:
        """Track one frame; returns {visible, points, rms_m, reinit, reacquired,
        confidence}. The prior is the motion model's prediction (:meth:`_predicted`); with
        too few object points (occluded, e.g. by the hand) the pose follows the prior and
        the confidence is 0; after ``reacquire_after`` frames without a confident fit a
        global re-acquisition (:meth:`_reacquire`) is tried (every ``reacquire_after``
        frames) and kept when it fits better. ``fallback``: depth to use instead (the
        fill) when ``depth`` (the matches) gives too few object points (``depth`` of the
        result: "matches" | "filled")."""
        out = dict(visible=False, points=0, rms_m=float("nan"), reinit=False,
                   reacquired=False, confidence=0.0, depth="matches")
        if self.pose is None:
            return out
        last = self.pose.copy()
        prior = self._predicted()
        obj = self._object_points(depth, camera, T_world_cam, hand_mask, rgb, prior)
        if len(obj) < self.min_points and fallback is not None:
            depth, out["depth"] = fallback, "filled"
            obj = self._object_points(depth, camera, T_world_cam, hand_mask, rgb, prior)
        view = (depth, camera, T_world_cam, hand_mask)
        T, rms, n = prior, float("inf"), int(len(obj))
        conf = 0.0
        if len(obj) >= self.min_points:
            T, rms, n = self.icp(prior, obj)
            conf = self.confidence(T, rms, view)
            # re-initialise on a poor fit: above the absolute bound, or well above this
            # track's typical residual (a slide into a wrong local minimum); the
            # hypotheses are judged with the render-and-compare score, the winner by
            # its confidence
            typical = float(np.median(self._rms_hist)) if self._rms_hist else rms
            bound = min(self.max_residual_m, max(0.002, 1.6 * typical))
            if not (rms <= bound) or n < self.min_points:
                T2, rms2, _ = self.initialise(obj, T_hint=prior, view=view)
                out["reinit"] = True
                c2 = self.confidence(T2, rms2, view)
                if c2 > conf:
                    T, rms, conf = T2, rms2, c2
        # global re-acquisition only where the object has left the prior: the camera
        # sees through most of the prior's unhidden surface (an object merely hidden by
        # the hand, or still there under a poor fit, is not searched for elsewhere)
        self.visibility(prior, view)
        gone = self._through >= 0.5
        if gone and ((conf < self.accept_confidence
                      and (self._unseen + 1) % self.reacquire_after == 0)
                     or (out["reinit"] and conf < 0.5)):
            r = self._reacquire(depth, camera, T_world_cam, hand_mask, rgb, prior)
            if r is not None:
                c2 = self.confidence(r[0], r[1], view)
                if c2 > max(conf, self.accept_confidence):
                    T, rms, conf = r[0], r[1], c2
                    out["reacquired"] = True
        visible = bool(np.isfinite(rms)) and conf > 0.0
        if np.isfinite(rms) and rms <= self.max_residual_m:
            self._rms_hist = (self._rms_hist + [rms])[-30:]
        if visible and conf >= self.accept_confidence:
            self.pose = T
            # the velocity from two consecutive confident, tracked (not re-initialised)
            # frames, and only a plausible one (<= 5 cm, 0.5 rad per frame)
            self._velocity = None
            if self._unseen == 0 and conf >= 0.2 and not (out["reinit"] or
                                                          out["reacquired"]):
                dp = T[:3, 3] - last[:3, 3]
                w = Rotation.from_matrix(T[:3, :3] @ last[:3, :3].T).as_rotvec()
                if np.linalg.norm(dp) <= 0.05 and np.linalg.norm(w) <= 0.5:
                    self._velocity = (dp, w)
            self._unseen = 0
        else:  # the prior stands; the frame's confidence is the prior's
            self.pose = prior
            self._unseen += 1
            if visible:
                conf = self.confidence(prior, self.score(prior, obj), view)
                visible = conf > 0.0
        self.lost = self._unseen > 0
        out.update(visible=visible, points=int(n), rms_m=float(rms) if np.isfinite(rms)
                   else float("nan"), confidence=float(conf))
        return out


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
    """Rotation error (degrees) modulo the object's symmetry (:mod:`engine.twin.symmetry`:
    ``"z"`` a body of revolution, only the z axes compared; ``"z4"``, ``"x2"``, ... the
    least geodesic angle over the group)."""
    return float(np.degrees(rotation_angle_sym(R_est, R_true, symmetry)))


def mesh_symmetry(mesh: trimesh.Trimesh, tol_frac: float = 0.01) -> str:
    """The mesh's symmetry label (:func:`engine.twin.symmetry.detect_symmetry`)."""
    return detect_symmetry(mesh, tol_frac)
