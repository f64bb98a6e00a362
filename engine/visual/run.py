"""The visual branch of one episode: remove the human, render the robot at the executed
trajectory, blend — and, for a synthetic episode, measure it against the world's truth.

Outputs in ``out_dir`` (docs/formats.md):

* ``observation.mp4`` — the robot observation video õ_t = M ⊙ R + (1 − M) ⊙ Ī;
* ``removed.mp4`` — the human-removed video Ī_t;
* ``states.npz`` — the simulator state per video frame (``qpos`` [N,nq]) and every scene
  object's pose ``T_world_obj`` [N,K,4,4] (``object_names`` [K], sorted);
* ``masks.npz`` — ``removal`` (dilated arm/hand mask) and ``robot`` (visible-robot mask),
  bit-packed [N,H,ceil(W/8)] with their ``*_shape``;
* ``side_by_side.mp4`` — human | removed | robot, labelled (``visual.preview``);
* ``render.json`` — summary (frames, resolution, timings, fps, warnings);
* ``truth_masks.npz`` — only with ground truth: the true visible-robot and human masks;
* ``metrics.json`` — only with ground truth: ``removed_psnr_db``, ``removed_ssim``,
  ``human_pixels_left``, ``visible_mask_iou``, ``fps``, and the Fréchet distances to the
  "real robot" frames of the human video, an EgoMimic-style masked video and ours.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from engine.config import EngineConfig
from engine.episode import read_episode
from engine.episode.draw import put_label
from engine.episode.video import VideoWriter
from engine.sim import load_problem

from .objects import object_layer
from .removal import RemovalInput, dilate, remove_human
from .robot import blend, frame_states, object_poses, render_robot, robot_in_view

Progress = Callable[[int, int, str], None]
VERSION = "2"


class RenderError(ValueError):
    """Bad input to the visual branch (names the file and the problem)."""


def _load_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise RenderError(f"{path}: missing (the solver's solve.npz); run `egoengine solve`")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "qpos" not in z.files or "T_sim_world" not in z.files:
                raise RenderError(f"{path}: not a solve.npz (needs qpos and T_sim_world; has "
                                  f"{', '.join(z.files)})")
            return np.asarray(z["qpos"], float), np.asarray(z["T_sim_world"], float)
    except RenderError:
        raise
    except Exception as e:
        raise RenderError(f"{path}: unreadable trajectory ({type(e).__name__}: {e})") from e


def _hand_masks(twin_dir: Path, n: int, H: int, W: int) -> np.ndarray:
    from engine.twin.twin import read_hand_masks
    p = twin_dir / "twin.npz"
    try:
        m = read_hand_masks(p)
    except FileNotFoundError as e:
        raise RenderError(f"{p}: missing (twin artifact); run `egoengine twin`") from e
    except Exception as e:
        raise RenderError(f"{p}: unreadable hand masks ({type(e).__name__}: {e})") from e
    if m.shape[1:] != (H, W):
        raise RenderError(f"{p}: hand masks are {m.shape[2]}x{m.shape[1]} px, the video "
                          f"{W}x{H}: the twin was built from another video")
    if len(m) != n:
        raise RenderError(f"{p}: {len(m)} hand masks for {n} video frames")
    return m


def read_masks(path: str | Path) -> dict[str, np.ndarray]:
    """``masks.npz`` → {"removal": [N,H,W] bool, "robot": [N,H,W] bool} (``truth_masks.npz``
    → {"robot", "human"}: the true visible-robot and human masks)."""
    out = {}
    with np.load(path) as z:
        for k in [f[:-6] for f in z.files if f.endswith("_shape")]:
            n, h, w = (int(x) for x in z[f"{k}_shape"])
            out[k] = np.unpackbits(z[k], axis=-1, count=w).astype(bool).reshape(n, h, w)
    return out


def _twin_object_poses(twin_dir: Path) -> dict[str, np.ndarray]:
    with np.load(twin_dir / "twin.npz") as z:
        return {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("object_poses/")}


def egomimic_style(rgb: np.ndarray, mask: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """The EgoMimic-style baseline: the human region painted a flat robot-like colour."""
    out = rgb.copy()
    out[mask] = colour.astype(np.uint8)
    return out


def run_render(episode_dir: str | Path, twin_dir: str | Path, retarget_dir: str | Path,
               trajectory: str | Path, out_dir: str | Path, cfg: EngineConfig | None = None,
               progress: Progress | None = None, truth: bool | None = None) -> dict:
    """Run the visual branch; returns the summary written to ``render.json``. ``truth``:
    measure against the synthetic world (default: ``visual.measure`` and the episode has
    ground truth)."""
    cfg = cfg or EngineConfig()
    vc = cfg.visual
    episode_dir, twin_dir, out = Path(episode_dir), Path(twin_dir), Path(out_dir)
    ep = read_episode(episode_dir, validate=False)
    cam = ep.camera
    N, W, H = ep.num_frames, cam.width, cam.height
    qpos, T_sim_world = _load_trajectory(Path(trajectory))
    problem = load_problem(episode_dir, twin_dir, retarget_dir, cfg)
    scene = problem.scene
    if qpos.ndim != 2 or qpos.shape[1] != scene.model.nq:
        raise RenderError(f"{trajectory}: qpos is {list(qpos.shape)}, the scene has nq = "
                          f"{scene.model.nq}: the trajectory belongs to another scene")
    warns: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        states = frame_states(qpos, scene.qpos0, N, where=str(trajectory))
    warns += [str(w.message) for w in caught]
    for w in warns:
        warnings.warn(w, stacklevel=2)
    T_sim_cam = T_sim_world[None] @ ep.camera_poses
    T_world_sim = np.linalg.inv(T_sim_world)
    poses = object_poses(scene, states)
    names = sorted(poses)
    T_world_obj = np.stack([T_world_sim[None] @ poses[k] for k in names], axis=1)
    in_view = robot_in_view(scene, states, cam.K, T_sim_cam, W, H)
    if not in_view.any():
        raise RenderError(f"{ep.root / 'camera_poses.npy'}: the robot is out of view in all "
                          f"{N} frames (camera poses and the twin's T_sim_world do not look "
                          "at the workspace)")
    hand = _hand_masks(twin_dir, N, H, W)
    t0 = time.perf_counter()
    rgb = np.stack(list(ep.rgb_frames()))
    depth = np.stack([ep.depth(i) for i in range(N)]) if ep.has_depth else None
    if depth is None:
        warns.append(f"{ep.root / 'episode.json'}: no depth; human removal falls back to "
                     "per-frame OpenCV inpainting")
    removal = dilate(hand, vc.dilate_px)
    layer = None
    if vc.inpainter == "propagate" and depth is not None:
        layer = object_layer(ep.meshes(), _twin_object_poses(twin_dir), cam.K,
                             ep.camera_poses, W, H)
    removed = remove_human(RemovalInput(rgb, removal, depth, cam.K, ep.camera_poses, layer),
                           vc, progress)
    t1 = time.perf_counter()
    R, M = render_robot(scene, states, cam.K, T_sim_cam, W, H, vc.mask_method, progress)
    obs = blend(R, M, removed, vc.feather_px)
    t2 = time.perf_counter()
    if not M.any():
        warns.append("the robot is hidden (occluded or out of view) in every frame")
    out.mkdir(parents=True, exist_ok=True)
    _write_video(out / "observation.mp4", obs, ep.fps)
    _write_video(out / "removed.mp4", removed, ep.fps)
    np.savez_compressed(out / "states.npz", qpos=states, object_names=np.array(names),
                        T_world_obj=T_world_obj)
    np.savez_compressed(out / "masks.npz", removal=np.packbits(removal, axis=-1),
                        removal_shape=np.array(removal.shape, np.int64),
                        robot=np.packbits(M, axis=-1), robot_shape=np.array(M.shape, np.int64))
    if vc.preview:
        _side_by_side(out / "side_by_side.mp4", rgb, removed, obs, ep.fps)
    t3 = time.perf_counter()
    fps = N / (t3 - t0)
    summary = dict(episode=ep.id, frames=N, resolution=[W, H], inpainter=vc.inpainter,
                   mask_method=vc.mask_method, robot_visible_frames=int(M.any((1, 2)).sum()),
                   removal_fraction=float(removal.mean()), fps=round(fps, 2),
                   timings_s=dict(removal=round(t1 - t0, 2), robot_blend=round(t2 - t1, 2),
                                  write=round(t3 - t2, 2), total=round(t3 - t0, 2)),
                   warnings=warns, version=VERSION, config=vc.model_dump(mode="json"))
    if truth is None:
        truth = vc.measure and ep.has_gt and \
            (ep.meta.extra or {}).get("generator") == "engine.synth"
    if truth:
        summary["metrics"] = measure(ep, scene, states, names, T_world_obj, T_sim_cam, rgb,
                                     removal, removed, obs, M, R, cfg, fps, out, progress)
    (out / "render.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def measure(ep, scene, states, names, T_world_obj, T_sim_cam, rgb, removal, removed, obs, M,
            R, cfg: EngineConfig, fps: float, out: Path, progress: Progress | None) -> dict:
    """Metrics against the synthetic truth; writes ``metrics.json`` and a truth preview."""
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
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    _write_video(out / "real_robot.mp4", real, ep.fps)
    np.savez_compressed(out / "truth_masks.npz", robot=np.packbits(vis, axis=-1),
                        robot_shape=np.array(vis.shape, np.int64),
                        human=np.packbits(gt_human, axis=-1),
                        human_shape=np.array(gt_human.shape, np.int64))
    return metrics


def _write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    with VideoWriter(path, fps, frames.shape[2], frames.shape[1]) as vw:
        for f in frames:
            vw.write(f)


def _side_by_side(path: Path, rgb: np.ndarray, removed: np.ndarray, obs: np.ndarray,
                  fps: float) -> None:
    N, H, W = rgb.shape[:3]
    with VideoWriter(path, fps, 3 * W, H) as vw:
        for t in range(N):
            row = np.concatenate([rgb[t], removed[t], obs[t]], axis=1)
            for k, txt in enumerate(("human", "removed", "robot")):
                put_label(row, txt, (k * W + 6, 16), scale=0.4)
            vw.write(row)
