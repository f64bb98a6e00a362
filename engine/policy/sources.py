"""Training sets for the ablation (issue #21 item 4, paper Tab. "ablation"): from the SAME
converted episodes, one dataset store per *source*, each a (frames, actions) pair.

============  ==========================================  =======================================
source        frames (``obs/rgb``)                        actions (``obs/proprio``, ``action``)
============  ==========================================  =======================================
``human``     the human video (the episode's ``rgb``      retargeted: the Replay controls
              video that ingest validated), decoded       (retarget's ``q_ref`` in the sim frame)
``visual``    the visual branch's robot frames (render's  retargeted
              lossless ``observation.npz``)
``action``    the human video                             solved: the solve stage's ``ctrl``
``full``      render's robot frames                       solved (= what the commit stage stores,
                                                          bit for bit)
``expert``    the solved controls replayed in the         solved actions; proprio = the replay's
              synthetic robot world of the episode's      own simulated joints, object poses the
              (task, seed, synth config), rendered by     replay's (:func:`expert_replay`)
              the simulator: true robot observations
============  ==========================================  =======================================

Columns, frames (sim frame: wrist x, y, z in m, roll, pitch, yaw and the fingers in rad; the
embodiment's ``proprio_names`` / ``action_names``):

* **solved** (:func:`solved_actions`): ``proprio_t`` = the simulated robot joints at video
  frame t, ``action_t`` = ``ctrl[t]``, the command from frame t to t + 1, the last one held
  past an early termination (``engine.pipeline.visual.solved_columns``, the commit stage's
  own code); object poses = render's simulated ones.
* **retargeted** (:func:`retargeted_actions`): the retargeted joint trajectory
  ``q_t = transform_q(q_ref, T_sim_world)`` (exactly the solver's reference) is the state,
  ``proprio_t = q_t``, and its Replay command is the action, ``action_t = q_{t+1}`` (the
  last held): the kinematic demonstration, as the solved one is the dynamic one. Object
  poses = the twin's (estimated from the video, world frame).

Every store has the same ``robot_type`` and column names, so one policy config trains on
each. An episode keeps its id, task, capture ``source`` (e.g. ``synthetic``) and metrics
(``sr`` = the solve's success in every training set, so a ``success_only`` selection picks
the same episodes from each); its provenance records ``training_set`` (the source's name,
its frames and actions), ``sources_version`` and where it came from (the converted store,
the committed attempt, the stage keys). A source store that already holds an episode built
from the same committed attempt by the same ``SOURCES_VERSION`` is left as it is.

A source is a small object: ``Source(name, frames=<FramesFn>, actions=<ActionsFn>)``; a new
one is a frames function and an actions function over :class:`EpisodeArtifacts` plus one
entry. The ``expert`` source (the stand-in for real-robot teleoperation) reads the synthetic
truth: it needs the episode's ``episode.json`` ``extra`` (``generator: engine.synth``,
``seed``, ``synth_config``, ``seconds``) to rebuild the world the episode was made in, so it
exists only for synthetic episodes; its replay's agreement with the solve (success, object
trajectories) is recorded in the provenance (``training_set.agreement``).

    from engine.policy.sources import build_source_stores
    built = build_source_stores("work/store", "work/sources")  # {name: summary}, <name>/ stores
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from engine.artifacts import RenderArtifact, RetargetArtifact, SolveArtifact, TwinArtifact
from engine.errors import ArtifactError, EgoEngineError
from engine.store.artifacts import ARTIFACTS_DIR
from engine.store.hashing import DEFAULT_TREE_IGNORE, hash_tree
from engine.store.store import DatasetStore, EpisodeNotFoundError, is_url

__all__ = ["SOURCES", "SOURCES_VERSION", "Actions", "EpisodeArtifacts", "Frames", "Source",
           "SourceError", "build_source_store", "build_source_stores", "converted_episodes",
           "ExpertReplay", "expert_actions", "expert_frames", "expert_replay", "human_frames",
           "retargeted_actions", "robot_frames", "solved_actions"]

#: Bump when what a source store holds for the same converted episode changes.
SOURCES_VERSION = "1"
#: The stages whose artifacts a source reads (commit's provenance names their keys).
_STAGES = ("ingest", "twin", "retarget", "solve", "render")


class SourceError(EgoEngineError, ValueError):
    """A training set cannot be built: an artifact or the episode folder is missing or does
    not fit (the message names the episode and the file)."""


# ---------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class EpisodeArtifacts:
    """Where one converted episode's inputs are: its folder and its stage artifacts, and
    what the commit stage recorded about it (the committed attempt, metrics, provenance)."""

    episode_id: str
    task: str
    capture_source: str  # the episode's own source (episode.json), e.g. "synthetic"
    fps: float
    frames: int
    episode_dir: Path
    stage_dirs: Mapping[str, Path]  # stage name -> committed artifact folder
    metrics: Mapping[str, Any] = field(default_factory=dict)
    provenance: Mapping[str, Any] = field(default_factory=dict)
    store: str = ""  # the converted store it was read from
    attempt: str = ""  # its committed attempt there

    def stage_dir(self, stage: str) -> Path:
        """The artifact folder of ``stage`` (:class:`SourceError` when it is gone)."""
        d = self.stage_dirs.get(stage)
        if d is None or not d.is_dir():
            raise SourceError(f"episode {self.episode_id}: the {stage} artifact "
                              f"{d if d is not None else '(no key recorded)'} is missing "
                              "(was the work folder moved or cleaned? convert it again)")
        return d

    @classmethod
    def from_store(cls, store: DatasetStore | str | os.PathLike[str], episode_id: str,
                   work: str | os.PathLike[str] | None = None,
                   check_episode: bool = True) -> EpisodeArtifacts:
        """The inputs of episode ``episode_id`` committed to ``store`` by the convert flow:
        its stage artifacts under ``<work>/artifacts/<stage>/<key>/`` (the keys its
        provenance records; ``work`` defaults to the store folder, as the flow's does) and
        its episode folder (``provenance.source_path``). ``check_episode``: the folder's
        content hash must still be the one that was converted."""
        ds = store if isinstance(store, DatasetStore) else DatasetStore(store, read_only=True)
        try:
            reader = ds.open_episode(episode_id)
        except EpisodeNotFoundError as e:
            raise SourceError(str(e)) from None
        prov = reader.provenance
        keys = prov.get("stage_keys")
        if not isinstance(keys, Mapping) or any(s not in keys for s in _STAGES):
            raise SourceError(f"{ds.root}: episode {episode_id}: its provenance has no stage "
                              f"keys for {', '.join(_STAGES)} (not committed by the convert "
                              "flow's commit stage)")
        if work is None:
            if is_url(str(ds.root)):
                raise SourceError(f"store {ds.root} is a URL: give work, the convert flow's "
                                  "work folder (its stage artifacts)")
            work = ds.root
        base = Path(work) / ARTIFACTS_DIR
        folder = Path(str(prov.get("source_path", "")))
        if not str(prov.get("source_path", "")) or not folder.is_dir():
            raise SourceError(f"episode {episode_id}: its episode folder {folder} (the "
                              f"commit's provenance.source_path) is missing")
        if check_episode and prov.get("episode_hash") and \
                hash_tree(folder, ignore=DEFAULT_TREE_IGNORE) != prov["episode_hash"]:
            raise SourceError(f"episode {episode_id}: the folder {folder} changed since it was "
                              "converted (its content hash differs from the commit's "
                              "provenance.episode_hash); convert it again")
        return cls(episode_id=episode_id, task=reader.task, capture_source=reader.source,
                   fps=reader.fps, frames=reader.frames, episode_dir=folder,
                   stage_dirs={s: base / s / str(keys[s]) for s in _STAGES},
                   metrics=dict(reader.metrics), provenance=dict(prov), store=str(ds.root),
                   attempt=reader.attempt)


def converted_episodes(store: DatasetStore | str | os.PathLike[str],
                       work: str | os.PathLike[str] | None = None,
                       episode_ids: Iterable[str] | None = None) -> list[EpisodeArtifacts]:
    """:meth:`EpisodeArtifacts.from_store` of every committed episode of ``store`` (or of
    ``episode_ids``), sorted by id."""
    ds = store if isinstance(store, DatasetStore) else DatasetStore(store, read_only=True)
    ids = sorted(episode_ids) if episode_ids is not None else [e.id for e in ds.episodes()]
    return [EpisodeArtifacts.from_store(ds, i, work) for i in ids]


# ---------------------------------------------------------------------------- providers
@dataclass
class Frames:
    """What a frames provider gives: ``rgb`` uint8 [N,H,W,3] and, for robot frames, the
    visible-robot mask bool [N,H,W]; ``what`` says where they come from (provenance)."""

    rgb: np.ndarray
    robot_visible_mask: np.ndarray | None
    what: str


@dataclass
class Actions:
    """What an actions provider gives: ``proprio`` [N,D] and ``action`` [N,A] float32
    (sim frame), the object poses ``T_world_obj`` [N,K,4,4] of ``object_names``, the
    embodiment's ``robot_type`` and column names; ``what`` for the provenance."""

    proprio: np.ndarray
    action: np.ndarray
    object_poses: np.ndarray
    object_names: list[str]
    robot_type: str
    proprio_names: list[str]
    action_names: list[str]
    what: str
    #: recorded under the provenance's ``training_set.agreement`` when not empty
    agreement: dict[str, Any] = field(default_factory=dict)


FramesFn = Callable[[EpisodeArtifacts], Frames]
ActionsFn = Callable[[EpisodeArtifacts], Actions]


def _artifact(read: Callable[[], Any], episode: EpisodeArtifacts) -> Any:
    """``read()``, its :class:`ArtifactError` (which names the file) prefixed with the
    episode."""
    try:
        return read()
    except ArtifactError as e:
        raise SourceError(f"episode {episode.episode_id}: {e}") from None


def _check_frames(episode: EpisodeArtifacts, rgb: np.ndarray, where: Path) -> np.ndarray:
    if rgb.ndim != 4 or len(rgb) != episode.frames:
        raise SourceError(f"episode {episode.episode_id}: {where} has {len(rgb)} frames "
                          f"{list(rgb.shape)}, the episode {episode.frames}")
    return rgb


def human_frames(episode: EpisodeArtifacts) -> Frames:
    """The human video as ingest validated it: the episode folder's ``rgb`` video, decoded
    (RGB uint8; the same decoder every stage reads it with)."""
    from engine.episode import EpisodeError, read_episode

    try:
        ep = read_episode(episode.episode_dir, validate=False)
        path = ep.root / ep.meta.rgb
        if not path.is_file():
            raise SourceError(f"episode {episode.episode_id}: the human video {path} is "
                              "missing")
        rgb = np.stack(list(ep.rgb_frames()))
    except (EpisodeError, OSError) as e:
        raise SourceError(f"episode {episode.episode_id}: cannot read the human video of "
                          f"{episode.episode_dir}: {e}") from None
    return Frames(_check_frames(episode, rgb, path), None,
                  f"human video {ep.meta.rgb} of the episode folder")


def robot_frames(episode: EpisodeArtifacts) -> Frames:
    """The visual branch's robot observation frames: render's lossless
    ``observation.npz`` and its visible-robot mask (what the commit stage stores)."""
    d = episode.stage_dir("render")
    ren = _artifact(lambda: RenderArtifact.read(d), episode)
    return Frames(_check_frames(episode, ren.frames, d / RenderArtifact.FRAMES),
                  ren.robot_mask, f"render {RenderArtifact.FRAMES} (lossless)")


def _side(episode: EpisodeArtifacts, solve_summary: Mapping[str, Any]) -> str:
    from engine.episode import read_episode

    side = solve_summary.get("side")
    if side:
        return str(side)
    return read_episode(episode.episode_dir, validate=False).meta.hands[0]


def solved_actions(episode: EpisodeArtifacts) -> Actions:
    """The solved trajectory as the commit stage stores it (module docstring)."""
    from engine.pipeline.visual import solved_columns
    from engine.robots import get_robot

    sd, rd = episode.stage_dir("solve"), episode.stage_dir("render")
    sol = _artifact(lambda: SolveArtifact.read(sd), episode)
    ren = _artifact(lambda: RenderArtifact.read(rd, frames=False), episode)
    if len(ren.states) != episode.frames:
        raise SourceError(f"episode {episode.episode_id}: {rd / RenderArtifact.STATES} has "
                          f"{len(ren.states)} states, the episode {episode.frames} frames")
    proprio, action = solved_columns(sol, ren, episode.frames)
    robot, side = get_robot(sol.robot), _side(episode, sol.summary)
    return Actions(proprio, action, ren.T_world_obj, list(ren.object_names), robot.robot_type,
                   robot.proprio_names(side), robot.action_names(side),
                   f"solve {SolveArtifact.NPZ} ctrl ({sol.summary.get('mode', '?')}), render "
                   f"{RenderArtifact.STATES}")


def retargeted_actions(episode: EpisodeArtifacts) -> Actions:
    """The retargeted (Replay) trajectory: ``q_t`` = retarget's ``q_ref`` moved into the
    sim frame with the twin's ``T_sim_world`` (the solver's reference, bit for bit),
    ``proprio_t = q_t``, ``action_t = q_{t+1}`` (the last held); the twin's object poses."""
    from engine.robots import RobotError, get_robot
    from engine.sim.scene import transform_q

    td, rd, sd = (episode.stage_dir(s) for s in ("twin", "retarget", "solve"))
    ret = _artifact(lambda: RetargetArtifact.read(rd), episode)
    twin = _artifact(lambda: TwinArtifact.read(td, hand_masks=False), episode)
    sol = _artifact(lambda: SolveArtifact.read(sd), episode)  # the side the solver took
    where = rd / RetargetArtifact.NPZ
    side = _side(episode, sol.summary)
    if side not in ret.hands:
        raise SourceError(f"episode {episode.episode_id}: {where} has no {side!r} hand "
                          f"(it has {sorted(ret.hands)})")
    try:
        robot = get_robot(ret.robot)
    except RobotError as e:
        raise SourceError(f"episode {episode.episode_id}: {where}: {e}") from None
    if robot.robot_type != get_robot(sol.robot).robot_type:
        raise SourceError(f"episode {episode.episode_id}: {where} is for the {ret.robot}, "
                          f"{sd / SolveArtifact.NPZ} for the {sol.robot}")
    q_world = np.asarray(ret.hands[side].q_ref, float)
    N = episode.frames
    if q_world.ndim != 2 or q_world.shape != (N, robot.nq):
        raise SourceError(f"episode {episode.episode_id}: {where}: {side}_q_ref is "
                          f"{list(q_world.shape)}, expected [{N}, {robot.nq}] (frames, the "
                          f"{robot.name}'s joints)")
    if not np.isfinite(q_world).all():
        raise SourceError(f"episode {episode.episode_id}: {where}: {side}_q_ref has "
                          "non-finite values")
    q = transform_q(q_world, twin.T_sim_world)
    action = np.concatenate([q[1:], q[-1:]])
    names = sorted(twin.object_poses)
    if not names:
        raise SourceError(f"episode {episode.episode_id}: {td / TwinArtifact.NPZ} has no "
                          "object poses")
    poses = np.stack([np.asarray(twin.object_poses[n], float) for n in names], axis=1)
    if len(poses) != N or not np.isfinite(poses).all():
        raise SourceError(f"episode {episode.episode_id}: {td / TwinArtifact.NPZ}: object "
                          f"poses are {list(poses.shape)} (need {N} finite frames)")
    return Actions(q.astype(np.float32), action.astype(np.float32), poses, names,
                   robot.robot_type, robot.proprio_names(side), robot.action_names(side),
                   f"retarget {RetargetArtifact.NPZ} {side}_q_ref in the sim frame (Replay "
                   f"controls), twin {TwinArtifact.NPZ} object poses")


# ---------------------------------------------------------------------------- expert
@dataclass
class ExpertReplay:
    """The solved controls of one episode replayed in its synthetic robot world.

    ``frames`` uint8 [N,H,W,3] rendered by the simulator from the episode's camera (the
    robot hand in the human's place; no removal, no blending); ``actions``: ``proprio``
    [N,nq] the replay's simulated joints and ``action`` [N,nu] the solved commands (sim
    frame, as :func:`solved_actions`), ``object_poses`` [N,K,4,4] the replay's object
    bodies (world frame), ``agreement`` comparing the replay with the solve."""

    frames: np.ndarray
    actions: Actions


#: one replay kept: the expert's frames and actions providers of an episode share it
_REPLAY_CACHE: dict[tuple[str, ...], ExpertReplay] = {}


def _synthetic_world(episode: EpisodeArtifacts) -> tuple[Any, int, Any, float | None]:
    """(the episode, its seed, its SynthConfig, its seconds) from ``episode.json``'s
    ``extra`` as ``engine.synth.generate.synthesize`` records it: the synthetic truth."""
    from engine.config import SynthConfig
    from engine.episode import EpisodeError, read_episode

    where = episode.episode_dir / "episode.json"
    try:
        ep = read_episode(episode.episode_dir, validate=False)
    except (EpisodeError, OSError) as e:
        raise SourceError(f"episode {episode.episode_id}: cannot read {where}: {e}") from None
    extra = ep.meta.extra or {}
    missing = [k for k in ("seed", "synth_config") if k not in extra]
    if extra.get("generator") != "engine.synth" or missing:
        raise SourceError(
            f"episode {episode.episode_id}: {where} is not a synthetic episode with its "
            f"world recorded (generator {extra.get('generator')!r}, missing "
            f"{', '.join(missing) or 'nothing'}): the expert source replays the solved "
            "controls in the synthetic world that made the episode, and only engine.synth "
            "episodes have one")
    try:
        cfg = SynthConfig(**extra["synth_config"])
    except ValueError as e:
        raise SourceError(f"episode {episode.episode_id}: {where}: extra.synth_config is "
                          f"not a SynthConfig ({e})") from None
    seconds = extra.get("seconds")
    return ep, int(extra["seed"]), cfg, None if seconds is None else float(seconds)


def _check_same_world(episode: EpisodeArtifacts, ep: Any, world: Any) -> None:
    """The rebuilt world is the episode's: frame count, camera trajectory and the objects'
    initial poses (``gt/object_poses.npz``, when written) agree."""
    eid, where = episode.episode_id, episode.episode_dir
    if world.n_frames != episode.frames:
        raise SourceError(f"episode {eid}: the synthetic world rebuilt from "
                          f"{where / 'episode.json'} has {world.n_frames} frames, the episode "
                          f"{episode.frames} (its synth config or seconds differ)")
    cam_err = float(np.abs(world.T_world_cam - ep.camera_poses).max())
    if cam_err > 1e-6:
        raise SourceError(f"episode {eid}: the rebuilt world's camera trajectory differs "
                          f"from {where / 'camera_poses.npy'} (max {cam_err:.2e}): not the "
                          "world the episode was made in")
    from engine.synth.truth import gt_pose_errors

    start = {name: p[:1] for name, p in world.record().object_poses.items()}
    for name, err in gt_pose_errors(ep, start).items():
        if err > 1e-4:
            raise SourceError(f"episode {eid}: the rebuilt world's {name!r} starts "
                              f"{err:.2e} away from gt/object_poses.npz frame 0: not "
                              "the world the episode was made in")


def expert_replay(episode: EpisodeArtifacts) -> ExpertReplay:
    """The solved controls replayed in the synthetic robot world of the episode.

    Reads the synthetic truth (the stand-in for real-robot teleoperation may: a teleoperator
    stands in the real scene): the world is :class:`engine.sim.robot_world.RobotWorld` of
    the episode's (task, seed, synth config, seconds) from ``episode.json``, checked to be
    the episode's (frames, camera trajectory, initial object poses). The robot starts at the
    solved trajectory's first state (render's ``states`` frame 0) in the solve's sim frame
    (``solve.npz`` ``T_sim_world``), and executes ``action[t]`` (the solved commands as
    commit stores them, the last held past an early termination) from frame t to t + 1 for
    t < N - 1: N frames, each rendered from the episode's camera at that frame.

    ``agreement``: the solve's and the replay's task success, and the replay's object
    positions against render's simulated ones (world frame, m) over the solve's valid
    frames; the solve ran in the twin's scene (estimated objects), the replay in the true
    one, so they agree only as well as the twin. One replay is cached (the frames and the
    actions providers share it)."""
    from engine.pipeline.visual import solved_columns
    from engine.robots import get_robot
    from engine.sim.robot_world import RobotWorld, RobotWorldError
    from engine.visual.robot import finite_steps

    sd, rd = episode.stage_dir("solve"), episode.stage_dir("render")
    key = (episode.store, episode.episode_id, episode.attempt, str(episode.episode_dir),
           str(sd), str(rd))
    if key in _REPLAY_CACHE:
        return _REPLAY_CACHE[key]
    ep, seed, cfg, seconds = _synthetic_world(episode)
    sol = _artifact(lambda: SolveArtifact.read(sd), episode)
    ren = _artifact(lambda: RenderArtifact.read(rd, frames=False), episode)
    N = episode.frames
    if len(ren.states) != N:
        raise SourceError(f"episode {episode.episode_id}: {rd / RenderArtifact.STATES} has "
                          f"{len(ren.states)} states, the episode {N} frames")
    proprio_solved, action = solved_columns(sol, ren, N)
    robot, side = get_robot(sol.robot), _side(episode, sol.summary)
    try:
        world = RobotWorld(episode.task, seed, cfg, robot, side=side,
                           T_sim_world=sol.T_sim_world,
                           start_q=proprio_solved[0].astype(np.float64), seconds=seconds)
    except (RobotWorldError, ValueError, KeyError) as e:
        raise SourceError(f"episode {episode.episode_id}: cannot rebuild its synthetic robot "
                          f"world ({episode.task}, seed {seed}): {e}") from None
    try:
        _check_same_world(episode, ep, world)
        try:
            r = world.replay(action[:-1].astype(np.float64), render=True)
        except RobotWorldError as e:
            raise SourceError(f"episode {episode.episode_id}: replaying "
                              f"{sd / SolveArtifact.NPZ} in its synthetic world: {e}") from None
    finally:
        world.close()
    assert r.frames is not None
    names = list(world.object_names)
    poses = np.stack([r.record.object_poses[n] for n in names], axis=1)
    n_valid = min(finite_steps(sol.ctrl) + 1, N)
    errors: dict[str, dict[str, float]] = {}
    for k, name in enumerate(ren.object_names):
        if name in r.record.object_poses:
            d = np.linalg.norm(r.record.object_poses[name][:n_valid, :3, 3]
                               - ren.T_world_obj[:n_valid, k, :3, 3], axis=1)
            errors[name] = {"median": round(float(np.median(d)), 5),
                            "max": round(float(d.max()), 5),
                            "final": round(float(d[-1]), 5)}
    solve_success = bool(sol.summary.get("success"))
    replay_success = bool(r.success["success"])
    agreement = {
        "solve_success": solve_success, "replay_success": replay_success,
        "success_agrees": solve_success == replay_success,
        "replay_criteria": {str(k): (bool(v) if isinstance(v, (bool, np.bool_)) else
                                     round(float(v), 5))
                            for k, v in (r.success.get("criteria") or {}).items()},
        "frames_compared": int(n_valid),
        "task_object": world.setup.task_object,
        "object_position_error_m": errors,
        "proprio_wrist_gap_m_median": round(float(np.median(np.linalg.norm(
            r.proprio[:n_valid, :3] - proprio_solved[:n_valid, :3], axis=1))), 5),
        "world": {"task": episode.task, "seed": seed, "seconds": seconds,
                  "width": cfg.width, "height": cfg.height},
    }
    out = ExpertReplay(r.frames, Actions(
        r.proprio.astype(np.float32), action, poses, names, robot.robot_type,
        robot.proprio_names(side), robot.action_names(side),
        f"solve {SolveArtifact.NPZ} ctrl as commit stores it; proprio and object poses from "
        "its replay in the synthetic robot world", agreement=agreement))
    _REPLAY_CACHE.clear()
    _REPLAY_CACHE[key] = out
    return out


def expert_frames(episode: EpisodeArtifacts) -> Frames:
    """The expert replay's frames (:func:`expert_replay`), rendered by the simulator."""
    r = expert_replay(episode)
    world = r.actions.agreement["world"]
    return Frames(_check_frames(episode, r.frames, episode.episode_dir), None,
                  "the solved controls replayed in the synthetic robot world "
                  f"({world['task']}, seed {world['seed']}), "
                  "rendered by the simulator (true robot observations)")


def expert_actions(episode: EpisodeArtifacts) -> Actions:
    """The solved actions with the expert replay's own proprio and object poses."""
    a = expert_replay(episode).actions
    return replace(a, agreement=dict(a.agreement))


# ---------------------------------------------------------------------------- sources
@dataclass(frozen=True)
class Source:
    """One training set: a frames provider × an actions provider."""

    name: str
    frames: FramesFn
    actions: ActionsFn
    description: str = ""

    def build(self, episode: EpisodeArtifacts) -> dict[str, Any]:
        """The keyword arguments of :meth:`DatasetStore.write_episode` for ``episode``."""
        fr, ac = self.frames(episode), self.actions(episode)
        provenance = {
            "training_set": {"name": self.name, "frames": fr.what, "actions": ac.what,
                             **({"agreement": ac.agreement} if ac.agreement else {})},
            "sources_version": SOURCES_VERSION,
            "from": {"store": episode.store, "episode": episode.episode_id,
                     "attempt": episode.attempt, "episode_folder": str(episode.episode_dir)},
            **{k: v for k, v in episode.provenance.items()
               if k in ("stage_keys", "episode_hash", "code_version")},
        }
        return dict(rgb=fr.rgb, robot_visible_mask=fr.robot_visible_mask,
                    proprio=ac.proprio, action=ac.action, object_poses=ac.object_poses,
                    object_names=ac.object_names, fps=episode.fps,
                    source=episode.capture_source, task=episode.task,
                    metrics=dict(episode.metrics), provenance=provenance,
                    robot_type=ac.robot_type, proprio_names=ac.proprio_names,
                    action_names=ac.action_names)


#: The ablation's training sets (module docstring).
SOURCES: dict[str, Source] = {s.name: s for s in (
    Source("human", human_frames, retargeted_actions,
           "retargeted (Replay) actions + the human video"),
    Source("visual", robot_frames, retargeted_actions,
           "retargeted actions + the visual branch's robot frames"),
    Source("action", human_frames, solved_actions, "solved actions + the human video"),
    Source("full", robot_frames, solved_actions,
           "solved actions + the robot frames (EgoEngine; what convert commits)"),
    Source("expert", expert_frames, expert_actions,
           "the solved controls replayed in the synthetic robot world and rendered by the "
           "simulator (the real-robot teleoperation stand-in)"),
)}


def _up_to_date(store: DatasetStore, episode: EpisodeArtifacts, source: Source) -> bool:
    """Whether ``store`` holds ``episode`` built by ``source`` from the same attempt."""
    try:
        prov = store.open_episode(episode.episode_id).provenance
    except EpisodeNotFoundError:
        return False
    return (prov.get("sources_version") == SOURCES_VERSION
            and prov.get("training_set", {}).get("name") == source.name
            and prov.get("from", {}).get("attempt") == episode.attempt
            and prov.get("from", {}).get("store") == episode.store)


def build_source_store(source: Source | str, episodes: Sequence[EpisodeArtifacts],
                       out: str | os.PathLike[str]) -> dict[str, Any]:
    """Write ``episodes`` into the store ``out`` (created when missing) as ``source``
    makes them; an episode already there from the same committed attempt is skipped.
    Returns ``{"source", "store", "episodes": [ids], "written": [ids], "skipped": [ids]}``."""
    src = SOURCES[source] if isinstance(source, str) else source
    store = DatasetStore(out, create=True)
    written, skipped = [], []
    for ep in episodes:
        if _up_to_date(store, ep, src):
            skipped.append(ep.episode_id)
            continue
        try:
            store.write_episode(ep.episode_id, **src.build(ep))
        except ValueError as e:
            if isinstance(e, SourceError):
                raise
            raise SourceError(f"episode {ep.episode_id}, source {src.name}: the store "
                              f"refused it: {e}") from None
        written.append(ep.episode_id)
    return {"source": src.name, "store": str(store.root),
            "episodes": [e.episode_id for e in episodes], "written": written,
            "skipped": skipped}


def build_source_stores(store: DatasetStore | str | os.PathLike[str],
                        out_root: str | os.PathLike[str],
                        sources: Iterable[str] = tuple(SOURCES), *,
                        work: str | os.PathLike[str] | None = None,
                        episode_ids: Iterable[str] | None = None) -> dict[str, dict[str, Any]]:
    """One store per source, ``<out_root>/<source>``, from the committed episodes of the
    converted ``store`` (or ``episode_ids``; stage artifacts under ``work``, default the
    store folder). Returns ``{source: build_source_store(...) summary}``."""
    names = list(sources)
    unknown = [n for n in names if n not in SOURCES]
    if unknown:
        raise SourceError(f"unknown source(s) {unknown}; known: {', '.join(SOURCES)}")
    episodes = converted_episodes(store, work, episode_ids)
    if not episodes:
        raise SourceError(f"{store}: no committed episodes to build training sets from")
    return {n: build_source_store(SOURCES[n], episodes, Path(out_root) / n) for n in names}
