"""Ground truth for the visual branch, from the synthetic world that made an episode.

A synthetic episode is a deterministic function of (task, seed, synth config): the world
is rebuilt and its physics re-run (checked against the episode's ground-truth object poses),
then rendered

* without the human: the true background under the arm and hand (human removal truth);
* with the robot in it: the robot at the executed simulator states, the objects at their
  simulated poses, composited with the world by per-pixel depth (both opaque, no shadows):
  the "real robot" frames and the true visible-robot mask.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Mapping
from typing import Callable

import mujoco
import numpy as np

from engine.config import SynthConfig
from engine.episode import Episode
from engine.errors import EgoEngineError

from .generate import SimulatedEpisode, simulate_episode
from .render import HIDDEN_GROUP, FrameRenderer

Progress = Callable[[int, int, str], None]


class TruthError(EgoEngineError, ValueError):
    """The episode is not a reproducible synthetic episode."""


@dataclass
class SynthTruth:
    """The rebuilt world of a synthetic episode (human hidden)."""

    sim: SimulatedEpisode
    model: mujoco.MjModel  # the world model, human geoms in HIDDEN_GROUP
    object_names: list[str]
    width: int
    height: int

    def restore(self, k: int) -> mujoco.MjData:
        """World data at video frame k (objects where the human put them)."""
        return self.sim.sim.restore(self.sim.res, k)


def gt_pose_errors(ep: Episode, poses: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Max absolute error of ``poses[name]`` ([n,4,4] ``T_world_obj``, frames 0..n-1)
    against the episode's ground-truth poses (``gt/object_poses.npz``) of the same frames,
    for every object both have; ``{}`` when the episode wrote no ground-truth poses. The
    one place outside the generator that reads them for checking a rebuilt world."""
    gt = ep.gt_object_poses() or {}
    out = {}
    for name, truth in gt.items():
        if name in poses:
            got = np.asarray(poses[name], float)
            out[name] = float(np.abs(got - np.asarray(truth, float)[:len(got)]).max())
    return out


def rebuild(ep: Episode) -> SynthTruth:
    """Re-create the world of synthetic episode ``ep``; raises :class:`TruthError` when
    the episode was not made by ``engine.synth`` or the rebuild does not reproduce it."""
    extra = ep.meta.extra or {}
    where = ep.root / "episode.json"
    if extra.get("generator") != "engine.synth" or "seed" not in extra:
        raise TruthError(f"{where}: not a synthetic episode (no engine.synth generator / "
                         "seed): no ground truth to measure against")
    if "synth_config" in extra:
        cfg = SynthConfig(**extra["synth_config"])
    else:  # episodes written before the config was recorded: defaults + what the folder says
        cam = ep.camera
        cfg = SynthConfig(width=cam.width, height=cam.height, fps=float(ep.fps),
                          hfov_deg=float(extra.get("hfov_deg", 74.0)),
                          keypoint_noise_m=float(extra.get("keypoint_noise_m", 0.005)))
    e = simulate_episode(ep.meta.task, int(extra["seed"]), cfg, extra.get("seconds"))
    if e.n != ep.num_frames:
        raise TruthError(f"{where}: rebuilt world has {e.n} frames, the episode "
                         f"{ep.num_frames}: the synth config differs")
    for name, err in gt_pose_errors(ep, e.res.record.object_poses).items():
        if err > 1e-4:
            raise TruthError(f"{where}: the rebuilt world does not reproduce object "
                             f"{name!r} (max pose error {err:.2e})")
    model = e.info.model  # the world's own model: only this module renders it from here on
    model.geom_group[np.asarray(e.info.human_geom_ids, int)] = HIDDEN_GROUP
    return SynthTruth(e, model, [o.name for o in e.setup.objects], cfg.width, cfg.height)


def background_frames(tr: SynthTruth, progress: Progress | None = None) -> np.ndarray:
    """[N,H,W,3] uint8: every frame rendered exactly as the video, minus the human."""
    W, H = tr.width, tr.height
    out = np.empty((tr.sim.n, H, W, 3), np.uint8)
    with FrameRenderer(tr.model, W, H) as r:
        for k in range(tr.sim.n):
            out[k], _ = r.rgb_depth(tr.restore(k), "cam_left", depth=False)
            if progress and (k % 20 == 0 or k == tr.sim.n - 1):
                progress(k + 1, tr.sim.n, "truth background")
    return out


def _body_pose(m: mujoco.MjModel, d: mujoco.MjData, b: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = d.xmat[b].reshape(3, 3)
    T[:3, 3] = d.xpos[b]
    return T


def place_objects(tr: SynthTruth, d: mujoco.MjData, T_world_obj: dict[str, np.ndarray]) -> None:
    """Move the world's object geoms (after kinematics) so each object's body is at
    ``T_world_obj[name]`` — whatever joint the world gives it."""
    m = tr.model
    for name, T_new in T_world_obj.items():
        if name not in tr.sim.info.object_body_ids:
            continue
        b = tr.sim.info.object_body_ids[name]
        T_old = _body_pose(m, d, b)
        delta = T_new @ np.linalg.inv(T_old)
        for g in np.flatnonzero(m.geom_bodyid == b):
            R = d.geom_xmat[g].reshape(3, 3)
            d.geom_xmat[g] = (delta[:3, :3] @ R).ravel()
            d.geom_xpos[g] = delta[:3, :3] @ d.geom_xpos[g] + delta[:3, 3]


def robot_in_world(tr: SynthTruth, robot_rgb: np.ndarray, robot_depth: np.ndarray,
                   T_world_obj: list[dict[str, np.ndarray]], K: np.ndarray,
                   T_world_cam: np.ndarray, progress: Progress | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The robot composited into the true world by depth: ("real robot" frames
    [N,H,W,3] uint8, true visible-robot mask [N,H,W] bool). ``robot_rgb`` / ``robot_depth``
    are the robot alone (nothing else drawn) through the same camera; ``T_world_obj[t]``
    the objects' poses at frame t."""
    from engine.visual.pinhole import PinholeRenderer

    N, H, W = robot_depth.shape
    frames = np.empty((N, H, W, 3), np.uint8)
    vis = np.empty((N, H, W), bool)
    with PinholeRenderer(tr.model, K, W, H) as r:
        for t in range(N):
            d = tr.restore(t)
            place_objects(tr, d, T_world_obj[t])
            rgb, z = r.render(d, T_world_cam[t], depth=True)
            zr = robot_depth[t]
            vis[t] = (zr > 0) & ((z == 0) | (zr < z))
            frames[t] = np.where(vis[t][..., None], robot_rgb[t], rgb)
            if progress and (t % 20 == 0 or t == N - 1):
                progress(t + 1, N, "truth robot")
    return frames, vis
