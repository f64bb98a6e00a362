"""The last two stages: RENDER (engine.visual: human removal, robot render, blend) and
COMMIT (the episode into the dataset store, engine.store).

RENDER reads the episode, the twin (hand masks, object poses) and the solve artifact (the
trajectory and the compiled scene it ran in; render does not build the scene again); its
key therefore changes with a solver config change (solve and render run again, twin and
retarget stay cached). COMMIT writes one store episode — the lossless robot observation
frames, proprioception, actions, object poses (the states render drew), the visible-robot
mask, metrics and provenance (the keys of every stage it came from) — and records the
attempt in its artifact (the manifest alone: it writes no files of its own); a re-run with
the same inputs is Cached and writes nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from engine.artifacts import RenderArtifact, SolveArtifact
from engine.config import EngineConfig, StoreConfig
from engine.episode import EpisodeError, read_episode
from engine.robots import get_robot

from .stage import Stage, StageContext

__all__ = ["COMMIT", "RENDER", "solved_columns"]


def _render(ctx: StageContext) -> dict[str, Any]:
    from engine.visual.run import run_render
    assert isinstance(ctx.config, EngineConfig)
    s = run_render(ctx.input_dir("episode"), ctx.input_dir("twin"), ctx.input_dir("solve"),
                   ctx.out_dir, ctx.config, progress=ctx.progress)
    s.pop("config", None)  # the artifact's summary keeps it
    return s


def solved_columns(sol: SolveArtifact, ren: RenderArtifact,
                   frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(proprio [N,nq], action [N,nu]) float32 of the solved trajectory, as the commit stage
    stores them (sim frame; wrist x, y, z in m, roll, pitch, yaw and fingers in rad).
    proprio_t is the simulated robot joints at video frame t (render's states: frame 0 the
    initial state, frame t the state after control step t); action_t the command that leads
    from frame t to t + 1 (``ctrl[t]``); past an early termination (NaN rows) or the end of
    the trajectory the last command is held, as the states are."""
    from engine.visual.robot import finite_steps

    ctrl, states = sol.ctrl, ren.states
    proprio = states[:, :get_robot(sol.robot).nq]  # the robot's joints lead qpos
    action = np.empty((frames, ctrl.shape[1]))
    n = min(finite_steps(ctrl), frames)
    action[:n] = ctrl[:n]
    action[n:] = ctrl[n - 1] if n else states[0, :ctrl.shape[1]]
    return proprio.astype(np.float32), action.astype(np.float32)


def _commit(ctx: StageContext) -> dict[str, Any]:
    import subprocess

    from engine.store.store import DatasetStore

    ep = read_episode(ctx.input_dir("episode"), validate=False)
    sol = SolveArtifact.read(ctx.input_dir("solve"))
    ren = RenderArtifact.read(ctx.input_dir("render"))
    robot = get_robot(sol.robot)
    T_world_obj, names = ren.T_world_obj, ren.object_names
    N = ep.num_frames
    proprio, action = solved_columns(sol, ren, N)
    rgb = ren.frames  # lossless, exactly what render drew
    assert rgb is not None
    if len(rgb) != N:
        raise EpisodeError(f"{ctx.input_dir('render') / RenderArtifact.FRAMES}: {len(rgb)} "
                           f"frames, the episode {N}")
    solve_s, render_s = sol.summary, ren.summary
    side = str(solve_s.get("side") or ep.meta.hands[0])
    metrics = dict(sr=float(bool(solve_s.get("success"))), step=solve_s.get("step"),
                   reward=solve_s.get("reward"), cost=solve_s.get("cost"),
                   mode=solve_s.get("mode"), sim_steps=solve_s.get("sim_steps"),
                   visual=render_s.get("metrics", {}))
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    provenance = dict(stage_keys={name: ctx.manifest(name)["key"]
                                  for name in ("ingest", "twin", "retarget", "solve", "render")},
                      episode_hash=ctx.input_hashes["episode"], source_path=str(ep.root),
                      code_version=rev or "unknown")
    assert isinstance(ctx.config, StoreConfig)  # url None: the store beside the artifacts
    store = DatasetStore(ctx.config.url or ctx.artifacts.root)
    attempt = store.write_episode(
        ep.id, rgb=rgb, proprio=proprio, action=action,
        object_poses=T_world_obj, object_names=names, robot_visible_mask=ren.robot_mask,
        fps=ep.fps, source=ep.meta.source, task=ep.meta.task, metrics=metrics,
        provenance=provenance, robot_type=robot.robot_type,
        proprio_names=robot.proprio_names(side), action_names=robot.action_names(side))
    return dict(episode=ep.id, attempt=attempt, frames=N, sr=metrics["sr"], store=str(store.root))


# v3: reads the solver's compiled scene (no rebuild), writes lossless frames; "sim" and
# "retarget" left the key (the solve key already carries them);
# v4: the .mp4 previews are H.264 yuv420p (were mp4v)
RENDER = Stage(name="render", version="4", run=_render, config_section=("visual",),
               inputs=("episode", "twin", "solve"))
# v5: stores render's lossless frames (v4 decoded observation.mp4)
COMMIT = Stage(name="commit", version="5", run=_commit, config_section="store",
               inputs=("episode", "ingest", "twin", "retarget", "solve", "render"))
