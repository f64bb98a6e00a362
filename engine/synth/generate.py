"""One synthetic episode, end to end: sample the scene, let the human hand perform the
task in MuJoCo, render the egocentric streams and ground truth, write the canonical
episode folder (``engine.episode``) and a preview.

Everything is a deterministic function of (task, seed, config).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from engine.config import SynthConfig
from engine.episode import CameraIntrinsics, EpisodeWriter, HandTracks
from engine.errors import EgoEngineError
from engine.synth.camera import fovy_deg, head_trajectory, intrinsics
from engine.synth.hand import SKIN_RGBA_RANGE, HandParams, joint_names
from engine.synth.preview import write_preview
from engine.synth.render import FrameRenderer
from engine.synth.scene import SceneStyle, build_world, sample_room
from engine.synth.simulate import HumanSim
from engine.synth.tasks import TASKS, get_task

Progress = Callable[[int, int, str], None]
SOURCE = "synthetic"
MIN_TIME_SCALE = 0.75  # --seconds may compress the task plan to at most this factor
MAX_TIME_SCALE = 3.0


class SynthError(EgoEngineError, ValueError):
    """Bad synthesis request (unknown task, impossible duration, ...)."""


def _style(rng: np.random.Generator) -> SceneStyle:
    base = rng.uniform([0.35, 0.25, 0.15], [0.85, 0.75, 0.6])
    return SceneStyle(
        table_rgb1=tuple(base),
        table_rgb2=tuple(np.clip(base * rng.uniform(0.8, 0.95), 0, 1)),
        table_texture=str(rng.choice(["checker", "gradient", "flat"])),
        floor_rgb=tuple(rng.uniform(0.2, 0.5, 3)),
        light_dir=(float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-0.2, 0.8)), -1.0),
        light_diffuse=float(rng.uniform(0.45, 0.85)),
        ambient=float(rng.uniform(0.2, 0.45)))


def _hand(rng: np.random.Generator, cfg: SynthConfig, side: str) -> HandParams:
    lo, hi = (np.array(c) for c in SKIN_RGBA_RANGE)
    skin = lo + rng.uniform() * (hi - lo)
    return HandParams(side=side, hand_length_m=float(rng.uniform(*cfg.hand_length_range_m)),
                      skin_rgb=tuple(float(x) for x in skin),
                      sleeve_rgb=tuple(float(x) for x in rng.uniform(0.1, 0.7, 3)))


def project(K: np.ndarray, T_world_cam: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """Pixel (u, v) and depth z of world points [...,3] (OpenCV pinhole)."""
    T_cam_world = np.linalg.inv(T_world_cam)
    pc = p_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = pc[..., 2:3]
    uv = (pc[..., :2] / z) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return np.concatenate([uv, z], axis=-1)


def _noisy_tracks(rng, landmarks: np.ndarray, wrist: np.ndarray, noise_m: float,
                  slot: int) -> HandTracks:
    """Tracking output: landmarks with i.i.d. Gaussian noise of RMS 3-D error ``noise_m``
    and a wrist pose perturbed consistently (position as the landmarks, rotation
    ~1.5° per 5 mm)."""
    n = len(landmarks)
    tracks = HandTracks.missing(n)
    sigma = noise_m / np.sqrt(3.0)
    tracks.keypoints[:, slot] = landmarks + rng.normal(0, sigma, landmarks.shape)
    from scipy.spatial.transform import Rotation
    rot_sigma = np.radians(1.5) * (noise_m / 0.005)
    W = wrist.copy()
    if noise_m > 0:
        dR = Rotation.from_rotvec(rng.normal(0, rot_sigma / np.sqrt(3), (n, 3))).as_matrix()
        W[:, :3, :3] = W[:, :3, :3] @ dR
        W[:, :3, 3] += rng.normal(0, sigma, (n, 3))
    tracks.wrist_pose[:, slot] = W
    tracks.confidence[:, slot] = 1.0
    return tracks


def occluded_fraction(landmarks: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                      human_mask: np.ndarray) -> float:
    """Share (0..1) of the hand's in-frame landmarks [21,3] (world metres) that the camera
    does not see: no human pixel within ±1 px of the landmark's projection in the frame's
    true human mask [H,W] (an object or the table in front). Landmarks outside the image
    count as seen: a head-mounted tracker (Aria's) sees the hand with wider cameras than the
    RGB one. No landmark in the image: 0."""
    H, W = human_mask.shape
    uvz = project(K, T_world_cam, np.asarray(landmarks, float))
    ok = np.isfinite(uvz).all(axis=1) & (uvz[:, 2] > 0)
    uv = np.round(np.where(ok[:, None], uvz[:, :2], -1.0)).astype(int)
    u, v = uv[:, 0], uv[:, 1]
    inside = ok & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    if not inside.any():
        return 0.0
    hidden = 0
    for uu, vv in zip(u[inside], v[inside]):
        if not human_mask[max(vv - 1, 0):vv + 2, max(uu - 1, 0):uu + 2].any():
            hidden += 1
    return hidden / int(inside.sum())


def _dropouts(rng: np.random.Generator, occluded: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """[N] bool, True where the tracker loses the hand: bursts that start with probability
    ``track_dropout_rate · (1 + track_occlusion_dropout_gain · occluded)`` in a frame after
    a tracked one, last 1 + Geometric frames (mean ``track_dropout_mean_frames``, at most
    ``track_dropout_max_frames``) and are followed by at least one tracked frame."""
    n = len(occluded)
    drop = np.zeros(n, bool)
    p_more = 1.0 - 1.0 / cfg.track_dropout_mean_frames  # P(burst goes on), geometric
    k = 1  # frame 0 is tracked: the hand is found before it is lost
    while k < n:
        p = cfg.track_dropout_rate * (1.0 + cfg.track_occlusion_dropout_gain * occluded[k])
        if rng.uniform() < min(p, 1.0):
            length = 1
            while length < cfg.track_dropout_max_frames and rng.uniform() < p_more:
                length += 1
            drop[k:k + length] = True
            k += length + 1  # the frame after a burst is tracked
        else:
            k += 1
    return drop


def _realistic_tracks(rng: np.random.Generator, landmarks: np.ndarray, wrist: np.ndarray,
                      occluded: np.ndarray, cfg: SynthConfig, slot: int) -> HandTracks:
    """Tracking output as a head-camera hand tracker (Aria MPS) gives it (docs/
    synthetic_world.md "Hand tracks"): per frame k with occluded fraction o_k (0..1),

    * dropout bursts (:func:`_dropouts`): confidence -1, keypoints and wrist NaN;
    * keypoint noise of RMS 3-D error ``keypoint_noise_m · (1 + track_occlusion_noise_gain ·
      o_k)``, the wrist pose perturbed consistently (as :func:`_noisy_tracks`);
    * a rigid jitter of the whole hand about the true wrist (RMS ``track_wrist_jitter_m``,
      ``track_wrist_jitter_rad``), applied to keypoints and wrist pose alike;
    * confidence ``1 − 0.5 · o_k`` in tracked frames.
    """
    from scipy.spatial.transform import Rotation

    n = len(landmarks)
    occ = np.clip(np.asarray(occluded, float), 0.0, 1.0)
    drop = _dropouts(rng, occ, cfg)
    scale = 1.0 + cfg.track_occlusion_noise_gain * occ  # [N]
    sigma = cfg.keypoint_noise_m / np.sqrt(3.0) * scale  # per axis
    kp = landmarks + rng.normal(0.0, 1.0, landmarks.shape) * sigma[:, None, None]
    W = np.array(wrist, float)
    rot_sigma = np.radians(1.5) * (cfg.keypoint_noise_m / 0.005) * scale / np.sqrt(3)
    dR = Rotation.from_rotvec(rng.normal(0.0, 1.0, (n, 3)) * rot_sigma[:, None]).as_matrix()
    W[:, :3, :3] = W[:, :3, :3] @ dR
    W[:, :3, 3] += rng.normal(0.0, 1.0, (n, 3)) * sigma[:, None]
    # rigid jitter about the true wrist position: rotate, then shift, keypoints and wrist
    jR = Rotation.from_rotvec(rng.normal(0.0, cfg.track_wrist_jitter_rad / np.sqrt(3),
                                         (n, 3))).as_matrix()
    jt = rng.normal(0.0, cfg.track_wrist_jitter_m / np.sqrt(3), (n, 3))
    c = np.asarray(wrist, float)[:, :3, 3]  # [N,3] rotation centre
    kp = np.einsum("nij,nkj->nki", jR, kp - c[:, None]) + c[:, None] + jt[:, None]
    W[:, :3, :3] = jR @ W[:, :3, :3]
    W[:, :3, 3] = np.einsum("nij,nj->ni", jR, W[:, :3, 3] - c) + c + jt
    tracks = HandTracks.missing(n)
    ok = ~drop
    tracks.keypoints[ok, slot] = kp[ok]
    tracks.wrist_pose[ok, slot] = W[ok]
    tracks.confidence[ok, slot] = 1.0 - 0.5 * occ[ok]
    return tracks


@dataclass
class SimulatedEpisode:
    """Everything of one episode after physics, before rendering."""

    task: str
    seed: int
    spec: object
    setup: object
    hand: HandParams
    plan: object
    info: object
    sim: HumanSim
    res: object
    success: dict
    K: np.ndarray
    T_world_cam: np.ndarray
    table_top_z: float
    rng: np.random.Generator
    n: int


@dataclass
class EpisodeDraw:
    """The sampled, pre-physics part of an episode of (task, seed, config): the scene
    (objects at their initial poses), the human hand, the appearance, the task plan and the
    egocentric camera trajectory ``T_world_cam`` [n,4,4] (OpenCV, world frame). ``rng`` is
    the episode's generator after these draws (the hand tracks draw from it next)."""

    task: str
    seed: int
    spec: object
    setup: object
    hand: HandParams
    style: SceneStyle
    room: object
    plan: object
    K: np.ndarray
    T_world_cam: np.ndarray
    table_top_z: float
    rng: np.random.Generator
    n: int


def draw_episode(task: str, seed: int, cfg: SynthConfig | None = None,
                 seconds: float | None = None) -> EpisodeDraw:
    """Sample everything of (task, seed, cfg) that comes before physics; no simulation.
    Bad requests raise :class:`SynthError`. The robot world (``engine.synth.robot_world``)
    starts from this, so it has the human episode's room, objects and camera."""
    cfg = cfg or SynthConfig()
    if task not in TASKS:
        raise SynthError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    if seconds is not None and not (seconds > 0):
        raise SynthError(f"--seconds must be positive, got {seconds}")
    rng = np.random.default_rng([seed, TASKS.index(task)])
    spec = get_task(task)
    zt = float(rng.uniform(*cfg.table_height_range_m))
    setup = spec.setup(rng, zt)
    hand = _hand(rng, cfg, spec.hand_side)
    style = _style(rng)
    plan = spec.plan(setup, zt, hand.scale)
    if seconds is not None:
        factor = seconds / plan.duration
        if factor < MIN_TIME_SCALE:
            raise SynthError(f"--seconds {seconds:g} is too short for task {task!r}: its plan "
                             f"takes {plan.duration:.1f} s and may be compressed to at least "
                             f"{plan.duration * MIN_TIME_SCALE:.1f} s")
        if factor > MAX_TIME_SCALE:
            raise SynthError(f"--seconds {seconds:g} is too long for task {task!r} "
                             f"(at most {plan.duration * MAX_TIME_SCALE:.1f} s)")
        plan = plan.scaled(factor)
    fps = cfg.fps
    n = int(round(plan.duration * fps)) + 1
    K = intrinsics(cfg.width, cfg.height, cfg.hfov_deg)
    # the textured room draws from its own stream: same layout and motion as "plain"
    room = (sample_room(np.random.default_rng([seed, TASKS.index(task), 1]))
            if cfg.room == "textured" else None)
    t = np.arange(n) / fps
    hand_path = np.stack([plan(x)[0] for x in t])
    workspace = np.array([0.0, 0.3, zt])
    T_world_cam = head_trajectory(rng, t, hand_path, workspace,
                                  eye_height_m=float(rng.uniform(*cfg.eye_height_range_m)))
    return EpisodeDraw(task, seed, spec, setup, hand, style, room, plan, K, T_world_cam, zt,
                       rng, n)


def simulate_episode(task: str, seed: int, cfg: SynthConfig | None = None,
                     seconds: float | None = None,
                     progress: Progress | None = None) -> SimulatedEpisode:
    """Sample the scene for (task, seed, cfg) and run the human's physics (no rendering).
    Bad requests raise :class:`SynthError` before any physics (and before ``progress``)."""
    cfg = cfg or SynthConfig()
    e = draw_episode(task, seed, cfg, seconds)
    info = build_world(e.setup.objects, e.hand, e.style, table_top_z=e.table_top_z,
                       fps=cfg.fps, substeps=cfg.substeps, width=cfg.width, height=cfg.height,
                       fovy_deg=fovy_deg(e.K, cfg.height),
                       stereo_baseline_m=cfg.stereo_baseline_m,
                       hand_init_pos=e.plan(0.0)[0], room=e.room)
    sim = HumanSim(info, e.plan, e.T_world_cam, cfg.fps, e.hand.scale)
    if progress:
        progress(0, e.n, "physics")
    res = sim.run(e.n, e.spec.contact_pairs)
    success = e.spec.success(e.setup, res.record)
    return SimulatedEpisode(task, seed, e.spec, e.setup, e.hand, e.plan, info, sim, res,
                            success, e.K, e.T_world_cam, e.table_top_z, e.rng, e.n)


def synthesize(task: str, seed: int, out_dir: str | Path, cfg: SynthConfig | None = None,
               seconds: float | None = None, progress: Progress | None = None) -> dict:
    """Generate one episode folder at ``out_dir``; returns a JSON-able summary."""
    cfg = cfg or SynthConfig()
    t_start = time.perf_counter()
    e = simulate_episode(task, seed, cfg, seconds, progress)
    spec, setup, hand, plan, info, sim, res, success = (e.spec, e.setup, e.hand, e.plan, e.info,
                                                       e.sim, e.res, e.success)
    K, T_world_cam, zt, rng, n, fps = e.K, e.T_world_cam, e.table_top_z, e.rng, e.n, cfg.fps
    t_physics = time.perf_counter() - t_start

    names = [o.name for o in setup.objects]
    geom_label = np.zeros(info.model.ngeom + 1, np.uint8)  # index geom_id + 1 (−1 → 0)
    for k, name in enumerate(names):
        for g in info.object_geom_ids[name]:
            geom_label[g + 1] = k + 1
    human = np.zeros(info.model.ngeom + 1, bool)
    human[np.array(info.human_geom_ids) + 1] = True

    cam = CameraIntrinsics(width=cfg.width, height=cfg.height, K=K)
    slot = 1 if spec.hand_side == "right" else 0
    realistic = cfg.hand_tracks == "realistic"
    occluded = np.zeros(n)  # per frame: share of the hand's landmarks the camera cannot see
    if not realistic:
        tracks = _noisy_tracks(rng, res.landmarks, res.wrist_pose, cfg.keypoint_noise_m, slot)
    t_render0 = time.perf_counter()
    out_dir = Path(out_dir)
    preview_rgb, preview_idx = [], set(np.linspace(0, n - 1, cfg.preview_frames).astype(int))
    with FrameRenderer(info.model, cfg.width, cfg.height) as rnd:
        frames = _render_frame(sim, res, rnd, 0, cfg, geom_label, human)
        prompt = _prompt_point(frames["labels"], names.index(setup.task_object) + 1)
        extra = dict(seed=seed, generator="engine.synth", task_success=success["success"],
                     hand_length_m=hand.hand_length_m, table_top_z_m=zt,
                     keypoint_noise_m=cfg.keypoint_noise_m, hfov_deg=cfg.hfov_deg,
                     plan=[dict(t_s=k.t, phase=k.label) for k in plan.keyframes],
                     seconds=seconds, synth_config=cfg.model_dump(mode="json"))
        with EpisodeWriter(out_dir, episode_id=f"{task}_seed{seed}", source=SOURCE, task=task,
                           fps=fps, camera=cam, hands=[spec.hand_side],
                           task_object=setup.task_object, prompt_point=prompt,
                           stereo_baseline_m=cfg.stereo_baseline_m if cfg.write_stereo else None,
                           write_depth=cfg.write_depth, extra=extra,
                           stereo_codec=cfg.stereo_codec) as w:
            for k in range(n):
                if k > 0:
                    frames = _render_frame(sim, res, rnd, k, cfg, geom_label, human)
                w.add_frame(frames["rgb"], depth_m=frames["depth"] if cfg.write_depth else None,
                            stereo_right=frames.get("right"), gt_human_mask=frames["human"],
                            gt_object_labels=frames["labels"])
                if realistic:
                    occluded[k] = occluded_fraction(res.landmarks[k], K, T_world_cam[k],
                                                    frames["human"])
                if k in preview_idx:
                    preview_rgb.append((k, frames["rgb"], frames["human"]))
                if progress and (k % 10 == 0 or k == n - 1):
                    progress(k + 1, n, "render")
            t_render = time.perf_counter() - t_render0
            if realistic:
                tracks = _realistic_tracks(rng, res.landmarks, res.wrist_pose, occluded, cfg,
                                           slot)
            angles = np.full((n, 2, 20), np.nan)
            angles[:, slot] = res.joint_angles
            gt_kp = np.full((n, 2, 21, 3), np.nan, np.float32)
            gt_kp[:, slot] = res.landmarks
            gt_wrist = np.full((n, 2, 4, 4), np.nan)
            gt_wrist[:, slot] = res.wrist_pose
            contacts = {}
            for name in names:
                contacts[f"human_{name}"] = res.record.human_contact[name]
                contacts[f"fingers_{name}"] = res.record.finger_contact[name]
            for pair, v in res.record.pair_contact.items():
                contacts["pair_" + pair.replace("|", "__")] = v
            meshes = {o.name: o.mesh() for o in setup.objects}
            given = res.record.object_poses if cfg.write_object_poses else None
            w.finish(T_world_cam, tracks, meshes, object_poses=given, gt=dict(
                object_poses=res.record.object_poses, contacts=contacts, joint_angles=angles,
                joint_names=joint_names(spec.hand_side), keypoints=gt_kp, wrist_pose=gt_wrist,
                success=success, labels=names,
                meta=dict(contact_finger_order=["thumb", "index", "middle", "ring", "pinky", "palm"],
                          sim_steps=res.sim_steps, timestep_s=info.model.opt.timestep,
                          substeps=cfg.substeps, task_object=setup.task_object)))
    preview = {}
    if cfg.preview:
        preview = write_preview(out_dir, preview_rgb, tracks, T_world_cam, K, plan, success, cfg)
    elapsed = time.perf_counter() - t_start
    return dict(episode=str(out_dir), task=task, seed=seed, frames=n, fps=fps,
                seconds=round(n / fps, 3), resolution=[cfg.width, cfg.height],
                human_success=bool(success["success"]), success_criteria=success["criteria"],
                objects=names, task_object=setup.task_object, hand_length_m=hand.hand_length_m,
                sim_steps=res.sim_steps,
                hand_tracks=dict(model=cfg.hand_tracks, tracked_frames=int(
                    (tracks.confidence[:, slot] >= 0).sum()),
                    occluded_mean=round(float(occluded.mean()), 4)),
                timings_s=dict(physics=round(t_physics, 2),
                                                        render_write=round(t_render, 2),
                                                        total=round(elapsed, 2)),
                preview=preview)


def _render_frame(sim: HumanSim, res, rnd: FrameRenderer, k: int, cfg: SynthConfig,
                  geom_label: np.ndarray, human: np.ndarray) -> dict:
    data = sim.restore(res, k)
    rgb, depth = rnd.rgb_depth(data, "cam_left", depth=cfg.write_depth)
    ids = rnd.geom_ids(data, "cam_left") + 1
    out = dict(rgb=rgb, depth=depth, human=human[ids], labels=geom_label[ids])
    if cfg.write_stereo:
        out["right"], _ = rnd.rgb_depth(data, "cam_right", depth=False)
    return out


def _prompt_point(labels: np.ndarray, label: int) -> list[float] | None:
    """A pixel well inside the task object's frame-0 mask (max distance to its border)."""
    mask = (labels == label).astype(np.uint8)
    if mask.sum() < 4:
        return None
    import cv2
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return [float(u), float(v)]

