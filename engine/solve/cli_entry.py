"""Solve one episode and write its artifact (:class:`engine.artifacts.SolveArtifact`:
the trajectory, the metrics, the compiled scene for render, the preview; format there and in
docs/formats.md).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from engine.artifacts import SavedScene, SolveArtifact
from engine.config import EngineConfig
from engine.sim.problem import Problem, load_problem
from engine.sim.rollout import make_backend, make_variants

from .solver import Progress, SolveResult, rollout_batch, solve

def _wrist_quat(wrist_rpy: np.ndarray) -> np.ndarray:
    """[T,4] (w, x, y, z) from the wrist roll, pitch, yaw [T,3] (rad, intrinsic XYZ)."""
    xyzw = Rotation.from_euler("XYZ", wrist_rpy).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def to_artifact(problem: Problem, res: SolveResult, cfg: EngineConfig,
                backend: str | None = None) -> SolveArtifact:
    """The stage artifact of a solve: the trajectory, its summary (``backend``: the rollout
    backend and device it ran on) and the compiled scene it ran in."""
    sc = problem.scene
    robot = sc.robot
    g = robot.groups
    q = res.qpos[:, :robot.nq]
    rpy = q[:, g["wrist_rot"]]
    ref = problem.reference
    summary = dict(episode=problem.episode_id, task=problem.task, side=problem.side,
                   robot=robot.name,
                   **res.summary(), scene=sc.info, backend=backend,
                   config=cfg.solve.model_dump(mode="json"))
    return SolveArtifact(
        ctrl=res.ctrl, qpos=res.qpos, wrist_pos_m=q[:, g["wrist_pos"]],
        wrist_quat=np.where(np.isfinite(rpy[:, :1]), _wrist_quat(np.nan_to_num(rpy)), np.nan),
        finger_q_rad=q[:, g["fingers"]], robot=robot.name,
        joint_names=list(robot.joint_names(problem.side)), object_names=list(sc.tracked),
        object_pos_m=res.obj_pos, object_quat=res.obj_quat,
        ref_object_pos_m=ref.obj_pos[1:], ref_object_quat=ref.obj_quat[1:],
        tracking_error=res.e, grip=res.contact, T_sim_world=problem.T_sim_world,
        valid_steps=int(res.metrics.tau), summary=summary,
        scene=SavedScene(model=sc.model, side=sc.side, qpos0=np.asarray(sc.qpos0, float),
                         object_names=[o.name for o in sc.objects],
                         tracked=list(sc.tracked)))


def write_result(problem: Problem, res: SolveResult, out: Path, cfg: EngineConfig,
                 backend: str | None = None) -> dict:
    """Write the :class:`SolveArtifact` into ``out``; returns the summary."""
    return to_artifact(problem, res, cfg, backend).write(out)


def render_preview(problem: Problem, res: SolveResult, path: Path, width: int = 480) -> Path:
    """An mp4 of the executed trajectory: the XHand and the simulated objects in the twin,
    green spheres at the reference object positions, the step, e_t and the verdict."""
    import mujoco

    from engine.episode.draw import put_label
    from engine.episode.video import PreviewWriter

    sc = problem.scene
    m = sc.model
    h = int(round(width * 0.75)) // 2 * 2
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    centre = problem.reference.obj_pos[0].mean(0)
    cam.lookat[:] = centre + np.array([-0.05, 0.0, 0.05])
    cam.distance, cam.azimuth, cam.elevation = 1.0, 15.0, -35.0  # behind the robot
    C = res.metrics.c
    n = int(np.isfinite(res.e).sum())
    with mujoco.Renderer(m, h, width) as r, PreviewWriter(path, sc.fps, width, h) as vw:
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        for t in range(n):
            d.qpos[:] = res.qpos[t]
            mujoco.mj_forward(m, d)
            r.update_scene(d, cam)
            for k in range(len(sc.tracked)):
                if r.scene.ngeom >= r.scene.maxgeom:
                    break
                g = r.scene.geoms[r.scene.ngeom]
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.012, 0, 0]),
                                    problem.reference.obj_pos[t + 1, k], np.eye(3).ravel(),
                                    np.array([0.1, 0.9, 0.2, 0.6], np.float32))
                r.scene.ngeom += 1
            img = np.ascontiguousarray(r.render())
            ok = res.e[t] <= C
            txt = f"{res.mode}  step {t + 1}/{res.metrics.steps}  e={res.e[t]:.2f}/{C:.1f}"
            put_label(img, txt, (8, 20), (255, 255, 255) if ok else (255, 80, 80), 0.5)
            if res.contact[t]:
                put_label(img, "grip", (8, 40), (120, 255, 120), 0.5)
            vw.write(img)
        verdict = "SUCCESS" if res.metrics.success else f"TERMINATED at {res.metrics.tau}"
        last = img.copy()
        put_label(last, verdict, (8, h - 12), (120, 255, 120) if res.metrics.success
                  else (255, 80, 80), 0.7)
        for _ in range(int(sc.fps)):
            vw.write(last)
    return path


def run_solve(episode_dir: str | Path, twin_dir: str | Path, retarget_dir: str | Path,
              out_dir: str | Path, cfg: EngineConfig | None = None, mode: str | None = None,
              progress: Progress | None = None, max_steps: int | None = None,
              checkpoint: str | Path | None = None) -> dict:
    """Load the problem, solve it with ``mode`` (default ``cfg.solve.mode``) and write the
    :class:`SolveArtifact` and (``cfg.solve.preview``) its preview video. With
    ``checkpoint`` (a folder) a chunked solve saves itself after every committed chunk,
    resumes from there when started again, and removes the folder once written."""
    cfg = cfg or EngineConfig()
    problem = load_problem(episode_dir, twin_dir, retarget_dir, cfg, max_steps=max_steps)
    dr = cfg.solve.domain_randomization
    variants = make_variants(problem.scene, dr.rollouts, dr.mass_scale, dr.pair_margin_m,
                             seed=cfg.solve.mpc.seed)
    backend = make_backend(problem.scene, cfg.solve.backend, cfg.solve.threads, variants,
                           batch=rollout_batch(cfg.solve, mode),
                           gpu_min_batch=cfg.solve.gpu_min_batch)
    try:
        res = solve(problem, backend, cfg.solve, progress, mode=mode, checkpoint=checkpoint)
    finally:
        if hasattr(backend, "close"):
            backend.close()
    out = Path(out_dir)
    summary = write_result(problem, res, out, cfg, backend=f"{backend.name} ({backend.device})")
    if cfg.solve.preview:
        render_preview(problem, res, out / SolveArtifact.PREVIEW, cfg.solve.preview_width)
        summary["preview"] = str(out / SolveArtifact.PREVIEW)
    if checkpoint is not None:
        shutil.rmtree(checkpoint, ignore_errors=True)
    return summary
