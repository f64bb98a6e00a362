"""The solver's problem from the stage artifacts: twin + retarget → scene + reference.

Reads ``twin.npz`` (object poses ``T_world_obj``, ``T_sim_world``, table height) and
``retarget.npz`` (``<side>_q_ref``, world frame) and moves everything into the simulator
frame. One hand per episode for now (the first declared hand).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.config import EngineConfig
from engine.episode import read_episode
from engine.robots import RobotError, get_robot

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


def _load_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise SceneError(f"{path}: missing ({what}); run the earlier stage first")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # corrupt / truncated file
        raise SceneError(f"{path}: unreadable {what} ({type(e).__name__}: {e})") from e


def load_problem(episode_dir: str | Path, twin_dir: str | Path, retarget_dir: str | Path,
                 cfg: EngineConfig | None = None, max_steps: int | None = None) -> Problem:
    """Assemble the scene and the reference of one episode. ``max_steps`` truncates the
    reference (tests, previews). Raises :class:`SceneError` with the file and problem."""
    cfg = cfg or EngineConfig()
    ep = read_episode(episode_dir, validate=False)
    try:
        twin = _load_npz(Path(twin_dir) / "twin.npz", "twin artifact")
        ret = _load_npz(Path(retarget_dir) / "retarget.npz", "retarget artifact")
        side = ep.meta.hands[0]
        key = f"{side}_q_ref"
        if key not in ret:
            raise SceneError(f"{Path(retarget_dir) / 'retarget.npz'}: no {key!r} "
                             f"(hands in the episode: {ep.meta.hands})")
        q_world = ret[key]
        # the robot retargeting chose (artifacts from before the robot was recorded: XHand)
        robot_name = str(ret["robot"]) if "robot" in ret else "xhand"
        try:
            robot = get_robot(robot_name)
        except RobotError as e:
            raise SceneError(f"{Path(retarget_dir) / 'retarget.npz'}: {e}") from None
        if q_world.ndim != 2 or q_world.shape[1] != robot.nq:
            raise SceneError(f"{Path(retarget_dir) / 'retarget.npz'}: {key} has shape "
                             f"{q_world.shape}; the {robot.name} has {robot.nq} joints")
        T_sw = twin["T_sim_world"]
        n = len(q_world)
        if max_steps is not None:
            n = min(n, int(max_steps) + 1)
        meshes = ep.meshes()
        objs: list[SimObject] = []
        for k, poses in twin.items():
            if not k.startswith("object_poses/"):
                continue
            name = k.split("/", 1)[1]
            if name not in meshes:
                raise SceneError(f"{Path(twin_dir) / 'twin.npz'}: object {name!r} has no mesh "
                                 f"in {ep.root / 'episode.json'}")
            p = np.asarray(poses[:n], float)
            if not np.isfinite(p).all():
                raise SceneError(f"{Path(twin_dir) / 'twin.npz'}: object {name!r} has "
                                 "non-finite poses")
            objs.append(SimObject(name, meshes[name], T_sw[None] @ p))
        if not objs:
            raise SceneError(f"{Path(twin_dir) / 'twin.npz'}: no object poses")
        for o in objs:
            o.joint, o.slide_axis, o.slide_range_m = classify_motion(o.poses, cfg.sim)
            o.tracked = (o.name == ep.task_object if cfg.solve.objective.track_objects == "task"
                         else (o.joint != "fixed" or o.name == ep.task_object))
        q_sim = transform_q(q_world[:n], T_sw)
        scene = build_scene(objs, float(twin["table_height_m"]), q_sim[0], ep.fps, cfg.sim,
                            side, robot)
        ref = make_reference(objs, q_sim, cfg.solve.objective.lift_min_ref_m,
                             cfg.solve.objective.symmetry_tolerance_frac)
        return Problem(scene, ref, ep.id, ep.meta.task, side, T_sw)
    finally:
        ep.close()
