"""The visual branch of one episode: remove the human, render the robot at the executed
trajectory, blend — and, for a synthetic episode, measure it against the world's truth.

Reads the episode, the twin artifact (hand masks, object poses) and the solve artifact (the
trajectory and the compiled scene it ran in: render does not build the scene again);
writes a :class:`engine.artifacts.RenderArtifact` (the lossless observation frames that
commit stores, the mp4 previews, states, masks, summary; with ground truth the metrics —
``removed_psnr_db``, ``removed_ssim``, ``human_pixels_left``, ``visible_mask_iou``, ``fps``
and the Fréchet distances to the "real robot" frames of the human video, an EgoMimic-style
masked video and ours). File names and formats: engine/artifacts/render.py,
docs/formats.md.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from engine.artifacts import (RenderArtifact, SavedScene, SolveArtifact, TwinArtifact,
                              pack_masks, read_masks)
from engine.config import EngineConfig
from engine.episode import read_episode
from engine.episode.draw import put_label
from engine.episode.video import PreviewWriter, write_preview
from engine.errors import EgoEngineError

from .objects import object_layer
from .removal import RemovalInput, dilate, remove_human
from .robot import blend, frame_states, object_poses, render_robot, robot_in_view

__all__ = ["RenderError", "egomimic_style", "measure", "read_masks", "run_render"]

Progress = Callable[[int, int, str], None]
VERSION = "4"  # the render stage's version (engine/pipeline/visual.py RENDER)


class RenderError(EgoEngineError, ValueError):
    """Bad input to the visual branch (names the file and the problem)."""


def _hand_masks(twin: TwinArtifact, twin_dir: Path, n: int, H: int, W: int) -> np.ndarray:
    p = twin_dir / TwinArtifact.NPZ
    m = twin.hand_masks
    assert m is not None
    if m.shape[1:] != (H, W):
        raise RenderError(f"{p}: hand masks are {m.shape[2]}x{m.shape[1]} px, the video "
                          f"{W}x{H}: the twin was built from another video")
    if len(m) != n:
        raise RenderError(f"{p}: {len(m)} hand masks for {n} video frames")
    return m


def egomimic_style(rgb: np.ndarray, mask: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """The EgoMimic-style baseline: the human region painted a flat robot-like colour."""
    out = rgb.copy()
    out[mask] = colour.astype(np.uint8)
    return out


def run_render(episode_dir: str | Path, twin_dir: str | Path, solve_dir: str | Path,
               out_dir: str | Path, cfg: EngineConfig | None = None,
               progress: Progress | None = None, truth: bool | None = None) -> dict:
    """Run the visual branch on the solve artifact in ``solve_dir`` (its trajectory and
    compiled scene); writes the :class:`RenderArtifact` into ``out_dir`` and returns its
    summary. ``truth``: measure against the synthetic world (default: ``visual.measure`` and
    the episode has ground truth)."""
    cfg = cfg or EngineConfig()
    vc = cfg.visual
    episode_dir, twin_dir, out = Path(episode_dir), Path(twin_dir), Path(out_dir)
    ep = read_episode(episode_dir, validate=False)
    cam = ep.camera
    N, W, H = ep.num_frames, cam.width, cam.height
    sol = SolveArtifact.read(solve_dir, scene=True)
    scene = sol.scene
    assert scene is not None
    qpos, T_sim_world = np.asarray(sol.qpos, float), np.asarray(sol.T_sim_world, float)
    where = str(Path(solve_dir) / SolveArtifact.NPZ)
    if qpos.ndim != 2 or qpos.shape[1] != scene.model.nq:
        raise RenderError(f"{where}: qpos is {list(qpos.shape)}, the scene has nq = "
                          f"{scene.model.nq}: the trajectory belongs to another scene")
    twin = TwinArtifact.read(twin_dir, depth=True)
    warns: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        states = frame_states(qpos, scene.qpos0, N, where=where)
    warns += [str(w.message) for w in caught]
    for w in warns:
        warnings.warn(w, stacklevel=2)
    T_sim_cam = T_sim_world[None] @ ep.camera_poses
    T_world_sim = np.linalg.inv(T_sim_world)
    poses = object_poses(scene.model, scene.object_names, states)
    names = sorted(poses)
    T_world_obj = np.stack([T_world_sim[None] @ poses[k] for k in names], axis=1)
    in_view = robot_in_view(scene, states, cam.K, T_sim_cam, W, H)
    if not in_view.any():
        raise RenderError(f"{ep.root / 'camera_poses.npy'}: the robot is out of view in all "
                          f"{N} frames (camera poses and the twin's T_sim_world do not look "
                          "at the workspace)")
    hand = _hand_masks(twin, twin_dir, N, H, W)
    t0 = time.perf_counter()
    rgb = np.stack(list(ep.rgb_frames()))
    # the depth the twin ran on: its estimate (twin_depth.npz, depth_source not given),
    # else the episode's own
    depth = twin.depth_m()
    if depth is not None and depth.shape != (N, H, W):
        raise RenderError(f"{twin_dir / TwinArtifact.DEPTH_NPZ}: depth is "
                          f"{list(depth.shape)}, the video {N} frames of {W}x{H}: the twin "
                          "was built from another video (or with max_frames)")
    if depth is None and ep.has_depth:
        depth = np.stack([ep.depth(i) for i in range(N)])
    if depth is None:
        warns.append(f"{ep.root / 'episode.json'}: no depth; human removal falls back to "
                     "per-frame OpenCV inpainting")
    removal = dilate(hand, vc.dilate_px)
    layer = None
    if vc.inpainter == "propagate" and depth is not None:
        layer = object_layer(ep.meshes(), twin.object_poses, cam.K, ep.camera_poses, W, H)
    removed = remove_human(RemovalInput(rgb, removal, depth, cam.K, ep.camera_poses, layer),
                           vc, progress)
    t1 = time.perf_counter()
    R, M = render_robot(scene, states, cam.K, T_sim_cam, W, H, vc.mask_method, progress)
    obs = blend(R, M, removed, vc.feather_px)
    t2 = time.perf_counter()
    if not M.any():
        warns.append("the robot is hidden (occluded or out of view) in every frame")
    art = RenderArtifact(frames=obs, states=states, object_names=names,
                         T_world_obj=T_world_obj, removal_mask=removal, robot_mask=M,
                         summary={}, fps=float(ep.fps), removed=removed)
    out.mkdir(parents=True, exist_ok=True)
    art.write_data(out)
    if vc.preview:
        _side_by_side(out / RenderArtifact.SIDE_BY_SIDE, rgb, removed, obs, ep.fps)
    if truth is None:
        truth = vc.measure and ep.has_gt and \
            (ep.meta.extra or {}).get("generator") == "engine.synth"
    t3 = time.perf_counter()
    fps = N / (t3 - t0)
    art.summary = dict(episode=ep.id, frames=N, resolution=[W, H], video_fps=float(ep.fps),
                       inpainter=vc.inpainter, mask_method=vc.mask_method,
                       robot_visible_frames=int(M.any((1, 2)).sum()),
                       removal_fraction=float(removal.mean()), fps=round(fps, 2),
                       timings_s=dict(removal=round(t1 - t0, 2), robot_blend=round(t2 - t1, 2),
                                      write=round(t3 - t2, 2), total=round(t3 - t0, 2)),
                       warnings=warns, version=VERSION, config=vc.model_dump(mode="json"))
    if truth:
        art.metrics = art.summary["metrics"] = measure(
            ep, scene, states, names, T_world_obj, T_sim_cam, rgb, removal, removed, obs, M,
            R, cfg, fps, out, progress)
    return art.write_summary(out)


def measure(ep, scene: SavedScene, states, names, T_world_obj, T_sim_cam, rgb, removal, removed,
            obs, M, R, cfg: EngineConfig, fps: float, out: Path,
            progress: Progress | None) -> dict:
    """Metrics against the synthetic truth (returned; the artifact writes them); writes the
    true masks and the "real robot" preview."""
    from engine.synth.truth import background_frames, rebuild, robot_in_world

    from .metrics import frechet_distance, get_encoder, iou, psnr_in, ssim_in
    from .robot import render_robot_alone

    vc = cfg.visual
    cam = ep.camera
    N, W, H = len(rgb), cam.width, cam.height
    tr = rebuild(ep)
    bg = background_frames(tr, progress)
    gt_human = np.stack([ep.gt_human_mask(i) for i in range(N)]).astype(bool)
    per_frame = [dict(zip(names, T_world_obj[t])) for t in range(N)]
    rr, rz = render_robot_alone(scene, states, cam.K, T_sim_cam, W, H)
    real, vis = robot_in_world(tr, rr, rz, per_frame, cam.K, ep.camera_poses, progress)
    colour = R[M].mean(0) if M.any() else np.array([128, 128, 140.0])
    ego = egomimic_style(rgb, removal, colour)
    enc = get_encoder(vc.fd_encoder, vc.fd_weights, vc.fd_image_px)
    f_real = enc(real)
    fd = {k: frechet_distance(enc(v), f_real) for k, v in
          (("human", rgb), ("egomimic", ego), ("ours", obs))}
    metrics = dict(
        removed_psnr_db=psnr_in(removed, bg, removal),
        removed_ssim=ssim_in(removed, bg, removal),
        human_pixels_left=float((gt_human & ~removal).sum() / max(int(gt_human.sum()), 1)),
        visible_mask_iou=iou(M, vis), fps=round(fps, 2),
        fd=dict(encoder=vc.fd_encoder, weights=vc.fd_weights, **{k: round(v, 4)
                                                                 for k, v in fd.items()}),
        robot_pixels_true=int(vis.sum()), robot_pixels_ours=int(M.sum()))
    write_preview(out / RenderArtifact.REAL_ROBOT, real, ep.fps)
    np.savez_compressed(out / RenderArtifact.TRUTH_MASKS, **pack_masks(vis, "robot"),
                        **pack_masks(gt_human, "human"))
    return metrics


def _side_by_side(path: Path, rgb: np.ndarray, removed: np.ndarray, obs: np.ndarray,
                  fps: float) -> None:
    N, H, W = rgb.shape[:3]
    with PreviewWriter(path, fps, 3 * W, H) as vw:
        for t in range(N):
            row = np.concatenate([rgb[t], removed[t], obs[t]], axis=1)
            for k, txt in enumerate(("human", "removed", "robot")):
                put_label(row, txt, (k * W + 6, 16), scale=0.4)
            vw.write(row)
