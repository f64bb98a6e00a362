"""The twin stage: depth → arm/hand masks → task-object 6-D track → alignment.

:func:`build_twin` (pure, in memory) and :func:`write_twin` (the stage artifact,
:class:`engine.artifacts.TwinArtifact`; format in docs/twin.md).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from engine.artifacts import TwinArtifact
from engine.config.models import TwinConfig
from engine.episode import Episode

from .align import Alignment, align_scene
from .depth import depth_backend
from .errors import TwinError
from .hand_mask import hand_mask_backend
from .object_track import FoundationPoseTracker, ICPTracker, check_mesh
from .track_filter import smooth_track

TWIN_VERSION = "3"  # 3: object_confidence, motion prior, re-acquisition, flip hypotheses
DEPTH_SCALE_M = 0.001  # TwinResult.depth_mm unit


def depth_with_confidence(ep: Episode, cfg: TwinConfig
                          ) -> tuple[str, Iterator[tuple[np.ndarray, np.ndarray | None]]]:
    """(backend name, iterator of (depth float32 [H, W] m, 0 = invalid; confidence
    float32 [H, W] in [0, 1] or None when the backend has none — every valid pixel is
    then a measurement))."""
    b = depth_backend(ep, cfg)
    if hasattr(b, "frames_with_confidence"):
        return b.name, b.frames_with_confidence(ep)
    return b.name, ((d, None) for d in b.frames(ep))


@dataclass
class TwinResult:
    """Everything the later stages need. Poses are ``T_world_obj`` [N,4,4] float64."""

    episode_id: str
    depth_source: str
    object_poses: dict[str, np.ndarray]
    object_visible: dict[str, np.ndarray]  # name -> [N] bool (tracked this frame)
    pose_source: dict[str, str]  # name -> "given" | "tracked"
    hand_masks: np.ndarray  # [N, H, W] bool
    alignment: Alignment
    track_log: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    # the estimated depth the twin ran on (uint16 mm [N, H, W], 0 = invalid), kept when
    # it is not the episode's given depth (human removal reads it); else None
    depth_mm: np.ndarray | None = None
    match_fraction: float | None = None  # mean fraction of pixels that are matches
    # name -> [N] float32 in [0, 1]: per-frame confidence of the pose (1 for given poses;
    # tracked: ICPTracker.confidence, 0 where not seen)
    object_confidence: dict[str, np.ndarray] = field(default_factory=dict)

    def summary(self) -> dict:
        """Small JSON-able summary (the artifact's summary file)."""
        return dict(
            version=TWIN_VERSION, episode_id=self.episode_id, depth_source=self.depth_source,
            frames=int(self.hand_masks.shape[0]),
            image_size=[int(self.hand_masks.shape[2]), int(self.hand_masks.shape[1])],
            objects={n: dict(pose_source=self.pose_source[n],
                             visible_frames=int(self.object_visible[n].sum()),
                             mean_confidence=round(float(np.mean(
                                 self.object_confidence[n])), 4)
                             if n in self.object_confidence else None)
                     for n in self.object_poses},
            hand_mask_fraction=float(self.hand_masks.mean()),
            table_height_m=self.alignment.table_height_m,
            alignment_source=self.alignment.source,
            T_sim_world=self.alignment.T_sim_world.tolist(),
            reinitialisations=int(sum(r.get("reinit", False) for r in self.track_log)),
            reacquisitions=int(sum(r.get("reacquired", False) for r in self.track_log)),
            depth_stored=self.depth_mm is not None,
            match_fraction=self.match_fraction,
            fill_frames=int(sum(r.get("depth") == "filled" for r in self.track_log)),
            seconds=round(self.seconds, 3))


def _keypoints_cam(ep: Episode, i: int) -> dict[int, np.ndarray]:
    T = np.linalg.inv(ep.camera_poses[i])
    out = {}
    for s in range(2):
        if ep.hands.confidence[i, s] >= 0:
            kp = ep.hands.keypoints[i, s].astype(np.float64)
            if np.all(np.isfinite(kp)):
                out[s] = kp @ T[:3, :3].T + T[:3, 3]
    return out


def build_twin(ep: Episode, cfg: TwinConfig | None = None,
               max_frames: int | None = None) -> TwinResult:
    """Build the digital twin of an episode (see the module docs). ``max_frames`` limits
    the work to the first frames (tests, previews). Raises TwinError."""
    cfg = cfg or TwinConfig()
    t0 = time.perf_counter()
    N, H, W = ep.num_frames, ep.camera.height, ep.camera.width
    if max_frames is not None:
        N = max(1, min(N, int(max_frames)))
    if not np.any(ep.hands.confidence[:N] >= 0) or not np.any(
            np.isfinite(ep.hands.keypoints[:N]).all(axis=(-1, -2))):
        raise TwinError(f"{ep.root / 'hands.npz'}: no hand keypoints in any frame "
                        "(all confidences -1 or NaN): cannot build the arm/hand mask")
    given = ep.object_poses() or {}
    meshes = ep.meshes()
    name = ep.task_object
    if name not in given:
        check_mesh(meshes[name], ep.mesh_path(name))
    src, depth_iter = depth_with_confidence(ep, cfg)
    keep_depth = src != "given"
    depth_mm = np.zeros((N, H, W), np.uint16) if keep_depth else None
    match_frac: list[float] = []
    masker = hand_mask_backend(cfg)
    tracker = None
    if name not in given:
        if cfg.object_tracker == "foundation_pose":
            FoundationPoseTracker(meshes[name])
        tracker = ICPTracker(meshes[name], gate_m=cfg.icp_gate_m,
                             max_residual_m=cfg.icp_max_residual_m,
                             min_points=cfg.min_object_points, iterations=cfg.icp_iterations,
                             yaw_hypotheses=cfg.init_yaw_hypotheses)
    masks = np.zeros((N, H, W), bool)
    poses = np.full((N, 4, 4), np.nan)
    visible = np.zeros(N, bool)
    conf_track = np.zeros(N, np.float32)
    log: list[dict] = []
    alignment = None
    for i, (depth, conf) in enumerate(depth_iter):
        if i >= N:
            break
        if depth_mm is not None and depth is not None:
            depth_mm[i] = np.clip(np.rint(depth / DEPTH_SCALE_M), 0, 65535).astype(np.uint16)
        # fits (table plane, ICP) on the measurements only; the mask on all depth
        fit = depth
        if conf is not None and depth is not None:
            fit = np.where(conf >= cfg.fit_min_confidence, depth, 0.0).astype(np.float32)
            match_frac.append(float((fit > 0).mean()))
        kps = _keypoints_cam(ep, i)
        rgb = ep.read_rgb(i)
        if i == 0:
            centre = (given[name][0][:3, 3] if name in given else None)
            if centre is None and ep.prompt_point is not None and depth is not None:
                u, v = (int(round(x)) for x in ep.prompt_point)
                z = depth[min(v, H - 1), min(u, W - 1)]
                if z > 0:
                    pc = ep.camera.unproject(np.array([u, v], float), float(z))
                    centre = ep.camera_poses[0][:3, :3] @ pc + ep.camera_poses[0][:3, 3]
            if centre is None:
                centre = ep.camera_poses[0][:3, 3] + ep.camera_poses[0][:3, 2] * 0.6
            rough = masker.mask(rgb, None, kps, ep.camera, ep.camera_poses[0]) if kps else None
            alignment = align_scene(fit, ep.camera, ep.camera_poses[0], centre, rough,
                                    cfg.robot_base_distance_m, cfg.fallback_table_height_m,
                                    cfg.table_ransac_iterations, cfg.table_inlier_m)
            table_z = alignment.table_height_m if alignment.source == "plane" else None
            if hasattr(masker, "table_z_m"):
                masker.table_z_m = table_z
        masks[i] = masker.mask(rgb, depth, kps, ep.camera, ep.camera_poses[i]) if kps else False
        if tracker is None or depth is None:
            continue
        if i == 0:
            tracker.table_z_m = table_z
        used = "matches" if fit is not depth else "depth"
        if tracker.pose is None:
            tracker.start(fit, ep.camera, ep.camera_poses[i], masks[i], ep.prompt_point,
                          rgb=rgb)
            if tracker.pose is None and fit is not depth:  # too few matches: the fill
                used = "filled"
                tracker.start(depth, ep.camera, ep.camera_poses[i], masks[i],
                              ep.prompt_point, rgb=rgb)
            if tracker.pose is None:
                log.append(dict(frame=i, visible=False, points=0, depth=used))
                continue
        r = tracker.step(fit, ep.camera, ep.camera_poses[i], masks[i], rgb,
                         fallback=depth if fit is not depth else None)
        r["frame"] = i
        if used == "depth":
            r["depth"] = used
        log.append(r)
        poses[i] = tracker.pose
        visible[i] = r["visible"]
        conf_track[i] = r["confidence"]
    if tracker is not None:
        if not visible.any():
            raise TwinError(f"task object {name!r} ({ep.mesh_path(name).name}) was never "
                            "visible: no depth points matched its mesh near the prompt "
                            "point in any frame")
        # hold the first/last tracked pose over frames before the first fix
        first = int(np.argmax(np.isfinite(poses[:, 0, 0])))
        poses[:first] = poses[first]
        for i in range(1, N):
            if not np.isfinite(poses[i, 0, 0]):
                poses[i] = poses[i - 1]
        poses = smooth_track(poses, conf_track)
    out_poses = {n: np.asarray(p, np.float64)[:N] for n, p in given.items()}
    vis = {n: np.ones(N, bool) for n in given}
    conf = {n: np.ones(N, np.float32) for n in given}
    srcs = {n: "given" for n in given}
    if tracker is not None:
        out_poses[name], vis[name], srcs[name] = poses, visible, "tracked"
        conf[name] = conf_track
    return TwinResult(ep.id, src, out_poses, vis, srcs, masks, alignment, log,
                      time.perf_counter() - t0, depth_mm,
                      float(np.mean(match_frac)) if match_frac else None, conf)


def to_artifact(result: TwinResult) -> TwinArtifact:
    """The stage artifact of a twin (what later stages read)."""
    return TwinArtifact(object_poses=result.object_poses, object_visible=result.object_visible,
                        object_confidence=result.object_confidence,
                        hand_masks=result.hand_masks,
                        T_sim_world=result.alignment.T_sim_world,
                        table_height_m=result.alignment.table_height_m,
                        summary=result.summary(), depth_mm=result.depth_mm)


def write_twin(result: TwinResult, out_dir: str | Path) -> dict:
    """Write the twin artifact (:class:`engine.artifacts.TwinArtifact`: ``twin.npz`` +
    ``twin.json``) into ``out_dir``; returns the summary."""
    return to_artifact(result).write(out_dir)
