"""The solver's problem from the stage artifacts: twin + retarget → scene + reference.

Reads the twin artifact (object poses ``T_world_obj`` — frames whose confidence is below
``solve.objective.reference_min_confidence`` interpolated from the confident ones —,
``T_sim_world``, table height) and
the retarget artifact (each hand's ``q_ref``, world frame; ``engine.artifacts``) and moves
everything into the simulator frame. One hand per episode for now (the first declared hand).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.artifacts import RetargetArtifact, TwinArtifact
from engine.config import EngineConfig
from engine.episode import read_episode
from engine.robots import RobotError, get_robot
from engine.twin.track_filter import interpolate_low_confidence

from .scene import (Reference, SceneError, SimObject, SimScene, build_scene, classify_motion,
                    make_reference, transform_q)


@dataclass
class Problem:
    """A scene, its reference and where they came from."""

    scene: SimScene
    reference: Reference
    episode_id: str
    task: str
    side: str
    T_sim_world: np.ndarray


def load_problem(episode_dir: str | Path, twin_dir: str | Path, retarget_dir: str | Path,
                 cfg: EngineConfig | None = None, max_steps: int | None = None) -> Problem:
    """Assemble the scene and the reference of one episode. ``max_steps`` truncates the
    reference (tests, previews). Raises :class:`SceneError` with the file and problem."""
    cfg = cfg or EngineConfig()
    ep = read_episode(episode_dir, validate=False)
    try:
        twin = TwinArtifact.read(twin_dir, hand_masks=False)
        ret = RetargetArtifact.read(retarget_dir)
        twin_npz = Path(twin_dir) / TwinArtifact.NPZ
        ret_npz = Path(retarget_dir) / RetargetArtifact.NPZ
        side = ep.meta.hands[0]
        if side not in ret.hands:
            raise SceneError(f"{ret_npz}: no {side!r} hand (hands in the episode: "
                             f"{ep.meta.hands})")
        q_world = ret.hands[side].q_ref
        try:  # the robot retargeting chose
            robot = get_robot(ret.robot)
        except RobotError as e:
            raise SceneError(f"{ret_npz}: {e}") from None
        if q_world.ndim != 2 or q_world.shape[1] != robot.nq:
            raise SceneError(f"{ret_npz}: {side}_q_ref has shape "
                             f"{q_world.shape}; the {robot.name} has {robot.nq} joints")
        T_sw = twin.T_sim_world
        n = len(q_world)
        if max_steps is not None:
            n = min(n, int(max_steps) + 1)
        meshes = ep.meshes()
        objs: list[SimObject] = []
        for name, poses in twin.object_poses.items():
            if name not in meshes:
                raise SceneError(f"{twin_npz}: object {name!r} has no mesh "
                                 f"in {ep.root / 'episode.json'}")
            p = np.asarray(poses[:n], float)
            if not np.isfinite(p).all():
                raise SceneError(f"{twin_npz}: object {name!r} has "
                                 "non-finite poses")
            conf = twin.object_confidence.get(name)
            if conf is not None:  # low-confidence frames: from the confident neighbours
                p = interpolate_low_confidence(
                    p, conf[:n], cfg.solve.objective.reference_min_confidence)
            objs.append(SimObject(name, meshes[name], T_sw[None] @ p))
        if not objs:
            raise SceneError(f"{twin_npz}: no object poses")
        for o in objs:
            o.joint, o.slide_axis, o.slide_range_m = classify_motion(o.poses, cfg.sim)
            o.tracked = (o.name == ep.task_object if cfg.solve.objective.track_objects == "task"
                         else (o.joint != "fixed" or o.name == ep.task_object))
        q_sim = transform_q(q_world[:n], T_sw)
        scene = build_scene(objs, twin.table_height_m, q_sim[0], ep.fps, cfg.sim,
                            side, robot)
        ref = make_reference(objs, q_sim, cfg.solve.objective.lift_min_ref_m,
                             cfg.solve.objective.symmetry_tolerance_frac)
        return Problem(scene, ref, ep.id, ep.meta.task, side, T_sw)
    finally:
        ep.close()
