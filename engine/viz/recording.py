"""A Rerun recording (``.rrd``) of one episode: what the human did and what the robot does.

    egoengine view EPISODE|STORE --rrd OUT.rrd [--episode ID] [--work DIR]

Sources, each used when present:

* the **human episode** (``episode.json`` folder; for a store episode the provenance's
  ``source_path``): per-frame camera pose ``T_world_cam`` and pinhole intrinsics, the RGB
  frames, the 21 hand keypoints per hand (world frame) and the given object poses;
* the **stage artifacts** of that episode (under ``WORK/artifacts``; for a store episode the
  provenance's stage keys, for an episode folder the newest committed chain whose inputs
  carry the folder's content hash): the twin's object poses, retarget's reference (wrist
  pose, palm and fingertips, finger joints), solve's executed robot (wrist pose, finger
  joints, tracking error, the chunk modes), render's removed and robot frames;
* the **store episode** (a dataset store): the robot observation frames, proprio / action
  columns, the committed object poses.

Entity paths (world frame z-up, metres; ``frame`` timeline = video frame index, ``time`` =
frame / fps in seconds; solver control step t is drawn at frame t + 1, the state after it)::

    world                                   ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/camera                            Transform3D T_world_cam per frame
    world/camera/image                      Pinhole K, W x H, RDF (OpenCV camera, static)
    world/camera/image/{rgb,removed,robot}  the human video, human removed, robot observation
    world/human/<side>/{keypoints,bones}    Points3D / LineStrips3D of the 21 landmarks
    world/objects/<name>                    Transform3D T_world_obj the human moved (the
                                            twin's track, else the episode's given poses)
    world/objects/<name>/mesh               Mesh3D (object frame, from the episode's mesh)
    world/sim_objects/<name>[/mesh]         the objects as the robot moved them in simulation
                                            (the store's / render's T_world_obj)
    world/retarget/<side>/wrist             Transform3D of the reference wrist (q_ref)
    world/retarget/<side>/{palm,tips}       Points3D of the retargeted palm and fingertips
    world/solve/wrist                       Transform3D of the executed wrist (solve.npz)
    plots/retarget/<side>/<joint>           Scalars: reference finger joints (rad)
    plots/solve/fingers/<joint>             Scalars: executed finger joints (rad)
    plots/solve/tracking_error              Scalars: e_t (and plots/solve/threshold C)
    plots/solve/mode                        Scalars: chunk mode level (replay 0, mpc 1, rl 2)
    solve/chunks                            TextLog per chunk: mode, steps, feasible
    plots/store/{proprio,action}/<column>   Scalars of the store episode's columns

Saved offline through a file sink (``RecordingStream.save``) with a default blueprint
(:func:`blueprint`: the 3D world, the three camera images, the curves, the chunk log): no
viewer is started.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from engine.errors import EgoEngineError

if TYPE_CHECKING:
    import rerun as rr

    from engine.episode import Episode
    from engine.store.reader import EpisodeReader

__all__ = ["ENTITY_ROOTS", "MODE_LEVEL", "ViewError", "write_recording"]

#: Top-level entity paths a recording may hold (see the module docstring).
ENTITY_ROOTS = ("world", "plots", "solve")
#: The chunk modes as a number, cheapest first (``plots/solve/mode``).
MODE_LEVEL = {"replay": 0, "mpc": 1, "rl": 2}
#: JPEG quality of the logged frames (the .rrd stays small; frames are for looking at).
JPEG_QUALITY = 85
_STAGES = ("twin", "retarget", "solve", "render")


class ViewError(EgoEngineError):
    """A path that is neither an episode nor a store, or an episode id the store lacks."""


@dataclass
class Sources:
    """What a recording is made from (each ``None`` when not found)."""

    episode_id: str
    fps: float
    episode: Episode | None = None
    store_episode: EpisodeReader | None = None
    artifacts: dict[str, Path] = field(default_factory=dict)  # stage -> artifact folder


# ---------------------------------------------------------------------- finding the sources
def _manifest(folder: Path) -> dict[str, Any] | None:
    try:
        m = json.loads((folder / "manifest.json").read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


def _chain_from_keys(arts: Any, keys: dict[str, Any]) -> dict[str, Path]:
    """Artifact folders of the stage keys ``{stage: key}`` that are committed."""
    found: dict[str, Path] = {}
    for stage in _STAGES:
        key = keys.get(stage)
        if not isinstance(key, str):
            continue
        try:
            m = arts.lookup(stage, key)
        except ValueError:  # not a stage key
            continue
        if m is not None:
            found[stage] = arts.dir_of(m)
    return found


def _chain_for_episode(arts: Any, episode_hash: str) -> dict[str, Path]:
    """The newest committed chain of stage artifacts made from the episode whose content
    hash is ``episode_hash``: the newest render (else solve, retarget, twin) and the
    upstream artifacts its inputs name."""
    newest: dict[str, tuple[str, dict[str, Any]]] = {}
    for stage in _STAGES:
        base = arts.base / stage
        if not base.is_dir():
            continue
        for d in base.iterdir():
            if d.name.startswith("."):
                continue
            m = _manifest(d)
            if m is None or m.get("stage") != stage or m.get("key") != d.name \
                    or m.get("inputs", {}).get("episode") != episode_hash:
                continue
            if stage not in newest or str(m.get("created_at", "")) > newest[stage][0]:
                newest[stage] = (str(m.get("created_at", "")), m)
    keys: dict[str, Any] = {}
    for stage in reversed(_STAGES):  # render first: its inputs pin solve and twin
        if stage in newest and stage not in keys:
            keys[stage] = newest[stage][1]["key"]
        if stage in keys:
            m = arts.lookup(stage, keys[stage])
            for up, k in (m or {}).get("inputs", {}).items():
                keys.setdefault(up, k)
    return _chain_from_keys(arts, keys)


def find_sources(path: str | Path, episode_id: str | None = None,
                 work: str | Path | None = None) -> Sources:
    """The sources of the recording of ``path``: an episode folder (with the artifacts under
    ``work``, default ``EPISODE/../<name>_work`` as the stage commands use) or a dataset
    store (episode ``episode_id``, default its first; artifacts under ``work``, default the
    store folder). Raises :class:`ViewError` naming the path."""
    from engine.episode import read_episode
    from engine.pipeline.stage import input_hash
    from engine.store.artifacts import ArtifactStore
    from engine.store.store import DatasetStore, StoreError, is_url

    p = Path(path)
    if not is_url(str(path)) and (p / "episode.json").is_file():
        ep = read_episode(p)
        if episode_id is not None and episode_id != ep.id:
            raise ViewError(f"{p}: the episode is {ep.id!r}, not {episode_id!r}")
        w = Path(work) if work else p.absolute().parent / f"{p.absolute().name}_work"
        chain = _chain_for_episode(ArtifactStore(w), input_hash("episode", p)) \
            if (w / "artifacts").is_dir() else {}
        return Sources(episode_id=ep.id, fps=ep.fps, episode=ep, artifacts=chain)
    try:
        store = DatasetStore(str(path) if is_url(str(path)) else p, read_only=True)
    except StoreError as e:
        raise ViewError(f"{path}: neither an episode folder (no episode.json) nor a dataset "
                        f"store ({e})") from None
    ids = [i.id for i in store.episodes()]
    if not ids:
        raise ViewError(f"{path}: the store has no committed episode")
    if episode_id is None:
        episode_id = ids[0]
    elif episode_id not in ids:
        raise ViewError(f"{path}: no committed episode {episode_id!r} (episodes: "
                        f"{', '.join(ids)})")
    sep = store.open_episode(episode_id)
    chain: dict[str, Path] = {}
    if work or not is_url(str(path)):
        arts = ArtifactStore(Path(work) if work else p.resolve())
        chain = _chain_from_keys(arts, sep.provenance.get("stage_keys", {}))
    src = sep.provenance.get("source_path")
    ep = None
    if isinstance(src, str) and (Path(src) / "episode.json").is_file():
        ep = read_episode(src, validate=False)
    return Sources(episode_id=episode_id, fps=sep.fps, episode=ep, store_episode=sep,
                   artifacts=chain)


# ---------------------------------------------------------------------- logging
def _rr() -> Any:
    try:
        import rerun
    except ImportError as e:
        raise ViewError("egoengine view needs the viz extra: pip install 'egoengine[viz]' "
                        "(rerun-sdk)") from e
    return rerun


def _set_frame(rec: rr.RecordingStream, i: int, fps: float) -> None:
    rec.set_time("frame", sequence=int(i))
    rec.set_time("time", duration=float(i) / fps)


def _scalars(rec: rr.RecordingStream, path: str, frames: np.ndarray, values: np.ndarray,
             fps: float) -> None:
    """One scalar series: ``values`` [T] at video frames ``frames`` [T] (non-finite left out)."""
    import rerun as rr

    v = np.asarray(values, np.float64)
    ok = np.isfinite(v)
    if not ok.any():
        return
    f = np.asarray(frames, np.int64)[ok]
    rec.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=f),
                                    rr.TimeColumn("time", duration=f / fps)],
                     columns=rr.Scalars.columns(scalars=v[ok]))


def _frames(rec: rr.RecordingStream, path: str, frames: Iterable[np.ndarray],
            fps: float) -> int:
    import rerun as rr

    n = 0
    for i, img in enumerate(frames):
        _set_frame(rec, i, fps)
        rec.log(path, rr.Image(np.ascontiguousarray(img)).compress(JPEG_QUALITY))
        n += 1
    return n


def _meshes(ep: Episode) -> dict[str, rr.Mesh3D]:
    """The episode's object meshes (object frame, metres) as Rerun meshes; unreadable ones
    are left out."""
    import rerun as rr
    import trimesh

    out = {}
    for name in ep.meta.objects:
        try:
            mesh = trimesh.load(ep.mesh_path(name), force="mesh")
        except (OSError, ValueError):
            continue
        out[name] = rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                              triangle_indices=np.asarray(mesh.faces, np.uint32),
                              vertex_normals=np.asarray(mesh.vertex_normals, np.float32))
    return out


def _log_episode(rec: rr.RecordingStream, ep: Episode,
                 meshes: dict[str, rr.Mesh3D] | None) -> None:
    """Camera, RGB, hand keypoints; with ``meshes`` also the given object poses (when the
    episode has them) and those meshes."""
    import rerun as rr

    from engine.episode.draw import SKELETON

    fps, cam = ep.fps, ep.camera
    rec.log("world/camera/image", rr.Pinhole(image_from_camera=cam.K,
                                             resolution=[cam.width, cam.height],
                                             camera_xyz=rr.ViewCoordinates.RDF), static=True)
    for i, T in enumerate(ep.camera_poses):
        _set_frame(rec, i, fps)
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    _frames(rec, "world/camera/image/rgb", ep.rgb_frames(), fps)
    kp = ep.hands.keypoints
    for side, k in zip(ep.meta.hands, ep.meta.hand_slots):
        for i in range(ep.num_frames):
            pts = kp[i, k]
            if not np.isfinite(pts).all():
                continue
            _set_frame(rec, i, fps)
            rec.log(f"world/human/{side}/keypoints", rr.Points3D(pts, radii=0.004))
            rec.log(f"world/human/{side}/bones",
                    rr.LineStrips3D([pts[[a, b]] for a, b in SKELETON], radii=0.002))
    given = ep.object_poses() if meshes is not None else None
    if given:
        _log_object_poses(rec, "world/objects", given, fps, meshes)


def _log_object_poses(rec: rr.RecordingStream, root: str, poses: dict[str, np.ndarray],
                      fps: float, meshes: dict[str, rr.Mesh3D] | None = None) -> None:
    """``poses``: name -> T_world_obj [N,4,4] at ``root/<name>`` (non-finite frames left
    out), with the object's axes and its mesh when ``meshes`` has it."""
    import rerun as rr

    for name, T in poses.items():
        rec.log(f"{root}/{name}", rr.TransformAxes3D(0.05), static=True)
        if meshes and name in meshes:
            rec.log(f"{root}/{name}/mesh", meshes[name], static=True)
        for i, Ti in enumerate(np.asarray(T, np.float64)):
            if not np.isfinite(Ti).all():
                continue
            _set_frame(rec, i, fps)
            rec.log(f"{root}/{name}", rr.Transform3D(translation=Ti[:3, 3], mat3x3=Ti[:3, :3]))


def _log_retarget(rec: rr.RecordingStream, folder: Path, fps: float) -> None:
    import rerun as rr

    from engine.artifacts import RetargetArtifact

    art = RetargetArtifact.read(folder)
    for side, h in art.hands.items():
        rec.log(f"world/retarget/{side}/wrist", rr.TransformAxes3D(0.04), static=True)
        n = len(h.q_ref)
        for i in range(n):
            if not bool(h.tracked[i]) or not np.isfinite(h.q_ref[i, :6]).all():
                continue
            _set_frame(rec, i, fps)
            R = Rotation.from_euler("XYZ", h.q_ref[i, 3:6]).as_matrix()
            rec.log(f"world/retarget/{side}/wrist",
                    rr.Transform3D(translation=h.q_ref[i, :3], mat3x3=R))
            rec.log(f"world/retarget/{side}/palm", rr.Points3D(h.palm_pos_m[i:i + 1],
                                                               radii=0.006))
            rec.log(f"world/retarget/{side}/tips", rr.Points3D(h.tip_pos_m[i], radii=0.005))
        frames = np.arange(n)
        for j, name in enumerate(h.joint_names):
            if j >= 6:  # the finger joints; the wrist is the transform above
                _scalars(rec, f"plots/retarget/{side}/{name}", frames, h.q_ref[:, j], fps)


def _log_solve(rec: rr.RecordingStream, folder: Path, fps: float) -> None:
    import rerun as rr

    from engine.artifacts import SolveArtifact

    art = SolveArtifact.read(folder)
    T = len(art.qpos)
    frames = np.arange(1, T + 1)  # the state after control step t is video frame t + 1
    T_world_sim = np.linalg.inv(art.T_sim_world)
    rec.log("world/solve/wrist", rr.TransformAxes3D(0.06), static=True)
    if art.wrist_pos_m.shape[-1] == 3 and art.wrist_quat.shape[-1] == 4:
        for t in range(min(T, art.valid_steps or T)):
            p, q = art.wrist_pos_m[t], art.wrist_quat[t]
            if not (np.isfinite(p).all() and np.isfinite(q).all()):
                continue
            R_sim = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
            _set_frame(rec, int(frames[t]), fps)
            rec.log("world/solve/wrist", rr.Transform3D(
                translation=T_world_sim[:3, :3] @ p + T_world_sim[:3, 3],
                mat3x3=T_world_sim[:3, :3] @ R_sim))
    names = art.joint_names[-art.finger_q_rad.shape[1]:] if art.finger_q_rad.ndim == 2 \
        and art.finger_q_rad.shape[1] and len(art.joint_names) >= art.finger_q_rad.shape[1] \
        else [f"finger_{j}" for j in range(art.finger_q_rad.shape[-1])]
    for j, name in enumerate(names):
        _scalars(rec, f"plots/solve/fingers/{name}", frames, art.finger_q_rad[:, j], fps)
    _scalars(rec, "plots/solve/tracking_error", frames, art.tracking_error, fps)
    C = art.summary.get("c")
    if isinstance(C, (int, float)):
        _scalars(rec, "plots/solve/threshold", frames, np.full(T, float(C)), fps)
    chunks = art.summary.get("chunks") or []
    if not chunks:  # a one-shot solve (replay): one "chunk" over the whole trajectory
        chunks = [dict(start=0, steps=T, mode=art.summary.get("mode", "replay"),
                       feasible=bool(art.summary.get("success")))]
    level = np.full(T, np.nan)
    for c in chunks:
        start, steps, mode = int(c.get("start", 0)), int(c.get("steps", 0)), str(c.get("mode"))
        level[start:start + steps] = MODE_LEVEL.get(mode, np.nan)
        _set_frame(rec, start + 1, fps)
        text = f"chunk at step {start}: {mode}, {steps} steps"
        if c.get("feasible") is not None:
            text += f", feasible={c['feasible']}"
        if c.get("tau") is not None and int(c["tau"]) < steps:
            text += f", terminated after {c['tau']} steps"
        if c.get("backtracked"):
            text += " (backtracked)"
        rec.log("solve/chunks", rr.TextLog(
            text, level="INFO" if c.get("feasible", True) else "WARN"))
    _scalars(rec, "plots/solve/mode", frames, level, fps)


def _log_render(rec: rr.RecordingStream, folder: Path, fps: float,
                robot_frames: bool) -> None:
    from engine.artifacts import RenderArtifact
    from engine.episode.video import iter_video

    if (folder / RenderArtifact.REMOVED).is_file():
        _frames(rec, "world/camera/image/removed", iter_video(folder / RenderArtifact.REMOVED),
                fps)
    if robot_frames:
        art = RenderArtifact.read(folder)
        assert art.frames is not None
        _frames(rec, "world/camera/image/robot", art.frames, fps)


def _log_store(rec: rr.RecordingStream, sep: EpisodeReader) -> None:
    fps = sep.fps
    _frames(rec, "world/camera/image/robot", (sep.rgb[i] for i in range(sep.frames)), fps)
    frames = np.arange(sep.frames)
    for what, arr, names in (("proprio", sep.proprio, sep.proprio_names),
                             ("action", sep.action, sep.action_names)):
        a = np.asarray(arr[:], np.float64)
        cols = names or [f"{what}_{j}" for j in range(a.shape[1])]
        for j, name in enumerate(cols):
            _scalars(rec, f"plots/store/{what}/{name}", frames, a[:, j], fps)


def blueprint() -> Any:
    """The recording's default layout: the 3D world over the human / removed / robot images
    (left), the reference, executed and stored curves and the chunk log (right)."""
    import rerun.blueprint as rrb

    def image(name: str) -> Any:
        return rrb.Spatial2DView(origin="world/camera/image", contents=f"$origin/{name}",
                                 name=name)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="world", name="world"),
                         rrb.Horizontal(image("rgb"), image("removed"), image("robot")),
                         row_shares=[3, 2]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/retarget", name="retarget q_ref (rad)"),
                rrb.TimeSeriesView(origin="plots/solve/fingers", name="solve fingers (rad)"),
                rrb.TimeSeriesView(origin="plots/solve", name="tracking error, chunk mode",
                                   contents=["$origin/tracking_error", "$origin/threshold",
                                             "$origin/mode"]),
                rrb.TimeSeriesView(origin="plots/store", name="store proprio / action"),
                rrb.TextLogView(origin="solve/chunks", name="solver chunks")),
            column_shares=[3, 2]),
        collapse_panels=True)


def write_recording(path: str | Path, rrd: str | Path, *, episode_id: str | None = None,
                    work: str | Path | None = None) -> dict[str, Any]:
    """Write the Rerun recording of ``path`` (an episode folder or a dataset store; see the
    module docstring) to the file ``rrd``; returns ``{"rrd", "episode", "sources"}`` with the
    sources used (``episode``, ``store``, and the stage names whose artifacts were read)."""
    rr = _rr()
    src = find_sources(path, episode_id, work)
    out = Path(rrd)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("egoengine", recording_id=f"egoengine-{src.episode_id}")
    rec.save(out, default_blueprint=blueprint())
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        fps = src.fps
        meshes = _meshes(src.episode) if src.episode is not None else {}
        if src.episode is not None:
            # the human's object poses: the twin's track (what the pipeline used), else given
            _log_episode(rec, src.episode, None if "twin" in src.artifacts else meshes)
        if "twin" in src.artifacts:
            from engine.artifacts import TwinArtifact
            twin = TwinArtifact.read(src.artifacts["twin"], hand_masks=False)
            _log_object_poses(rec, "world/objects", twin.object_poses, fps, meshes)
        # the robot's object poses: the store episode's, else render's
        sim = None
        if src.store_episode is not None:
            sep = src.store_episode
            poses = np.asarray(sep.object_poses[:], np.float64)  # [N,K,4,4]
            sim = {n: poses[:, k] for k, n in enumerate(sep.object_names)}
        elif "render" in src.artifacts:
            from engine.artifacts import RenderArtifact
            ren = RenderArtifact.read(src.artifacts["render"], frames=False)
            sim = {n: ren.T_world_obj[:, k] for k, n in enumerate(ren.object_names)}
        if sim:
            _log_object_poses(rec, "world/sim_objects", sim, fps, meshes)
        if "retarget" in src.artifacts:
            _log_retarget(rec, src.artifacts["retarget"], fps)
        if "solve" in src.artifacts:
            _log_solve(rec, src.artifacts["solve"], fps)
        if "render" in src.artifacts:
            _log_render(rec, src.artifacts["render"], fps,
                        robot_frames=src.store_episode is None)
        if src.store_episode is not None:
            _log_store(rec, src.store_episode)
        rec.flush()
    finally:
        rec.disconnect()
        if src.episode is not None:
            src.episode.close()
    used = [s for s in ("episode", "store") if getattr(
        src, "episode" if s == "episode" else "store_episode") is not None]
    return dict(rrd=str(out), episode=src.episode_id, sources=used + sorted(src.artifacts))
