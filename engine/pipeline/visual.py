"""The last two stages: RENDER (engine.visual: human removal, robot render, blend) and
COMMIT (the episode into the dataset store, engine.store).

RENDER reads the episode, the twin, the retarget (the scene) and the solver's trajectory;
its key therefore changes with a solver config change (solve and render run again, twin and
retarget stay cached). COMMIT writes one store episode — the robot observation frames,
proprioception, actions, object poses (from render's ``states.npz``: the states it drew),
the visible-robot mask, metrics and provenance (the keys of every stage it came from) — and records the attempt in its artifact; a re-run with
the same inputs is Cached and writes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from engine.config import EngineConfig, StoreConfig
from engine.episode import EpisodeError, read_episode
from engine.robots import XHAND, get_robot

from .stage import Stage, StageContext

__all__ = ["COMMIT", "RENDER"]


def _render(ctx: StageContext) -> dict[str, Any]:
    from engine.visual.run import run_render
    assert isinstance(ctx.config, EngineConfig)
    s = run_render(ctx.input_dir("episode"), ctx.input_dir("twin"), ctx.input_dir("retarget"),
                   ctx.input_dir("solve") / "solve.npz", ctx.out_dir, ctx.config)
    s.pop("config", None)  # render.json keeps it
    return s


def _commit(ctx: StageContext) -> dict[str, Any]:
    import subprocess

    from engine.episode.video import VideoReader
    from engine.store.store import DatasetStore
    from engine.visual.robot import finite_steps
    from engine.visual.run import read_masks

    ep = read_episode(ctx.input_dir("episode"), validate=False)
    solve_dir, render_dir = ctx.input_dir("solve"), ctx.input_dir("render")
    with np.load(solve_dir / "solve.npz") as z:
        ctrl = z["ctrl"]
        robot = get_robot(str(z["robot"])) if "robot" in z.files else XHAND
    with np.load(render_dir / "states.npz") as z:  # per video frame, as rendered
        states, T_world_obj = z["qpos"], z["T_world_obj"]
        names = [str(n) for n in z["object_names"]]
    N = ep.num_frames
    # the robot's joints lead qpos: wrist x, y, z (m), roll, pitch, yaw (rad), fingers (rad)
    proprio = states[:, :robot.nq]
    # the command that leads from frame t to t + 1; past an early termination (NaN rows)
    # or the end of the trajectory the last command is held, as the states are
    action = np.empty((N, ctrl.shape[1]))
    n = min(finite_steps(ctrl), N)
    action[:n] = ctrl[:n]
    action[n:] = ctrl[n - 1] if n else states[0, :ctrl.shape[1]]
    with VideoReader(render_dir / "observation.mp4") as vr:
        rgb = np.stack([vr.read(i) for i in range(len(vr))])
    if len(rgb) != N:
        raise EpisodeError(f"{render_dir / 'observation.mp4'}: {len(rgb)} frames, the "
                           f"episode {N}")
    mask = read_masks(render_dir / "masks.npz")["robot"]
    solve_s = json.loads((solve_dir / "solve.json").read_text())
    render_s = json.loads((render_dir / "render.json").read_text())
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
        ep.id, rgb=rgb, proprio=proprio.astype(np.float32), action=action.astype(np.float32),
        object_poses=T_world_obj, object_names=names, robot_visible_mask=mask, fps=ep.fps,
        source=ep.meta.source, task=ep.meta.task, metrics=metrics, provenance=provenance,
        robot_type=robot.robot_type, proprio_names=robot.proprio_names(side),
        action_names=robot.action_names(side))
    return dict(episode=ep.id, attempt=attempt, frames=N, sr=metrics["sr"], store=str(store.root))


def _errors() -> tuple[type[BaseException], ...]:
    from engine.sim import SceneError
    from engine.synth.truth import TruthError
    from engine.visual.run import RenderError
    return (EpisodeError, SceneError, RenderError, TruthError)


RENDER = Stage(name="render", version="2", run=_render, config_section=("sim", "visual"),
               inputs=("episode", "twin", "retarget", "solve"), permanent_errors=_errors())
COMMIT = Stage(name="commit", version="4", run=_commit, config_section="store",
               inputs=("episode", "ingest", "twin", "retarget", "solve", "render"),
               permanent_errors=(EpisodeError, ValueError))
