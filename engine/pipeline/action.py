"""The action-branch stages: TWIN, RETARGET, SOLVE (thin wrappers of engine.twin,
engine.retarget and engine.solve; formats in docs/formats.md, "Single-stage artifacts").

Inputs: ``episode`` (the episode folder, already validated by ingest) and the upstream
artifacts. The chain follows the design card (ingest → twin → retarget → solve): retarget
takes the twin as an input, so a twin change also re-runs retargeting (about a second per
video plus its overlay video).
"""

from __future__ import annotations

from typing import Any

from engine.config import EngineConfig
from engine.episode import read_episode

from .stage import Stage, StageContext

__all__ = ["RETARGET", "SOLVE", "TWIN"]


def _twin(ctx: StageContext) -> dict[str, Any]:
    from engine.twin import build_twin, write_twin
    ep = read_episode(ctx.input_dir("episode"), validate=False)
    try:
        return write_twin(build_twin(ep, ctx.config), ctx.out_dir)
    finally:
        ep.close()


def _retarget(ctx: StageContext) -> dict[str, Any]:
    from engine.retarget.cli_entry import run_retarget
    assert isinstance(ctx.config, EngineConfig)
    # the robot is chosen here: the retarget artifact records it, every later stage reads it
    return run_retarget(ctx.input_dir("episode"), ctx.out_dir, ctx.config.retarget,
                        validate=False, robot=ctx.config.robot.name)


def _solve(ctx: StageContext) -> dict[str, Any]:
    from engine.solve.cli_entry import run_solve
    assert isinstance(ctx.config, EngineConfig)
    # chunk checkpoints live beside the artifact under the stage key: a killed solve
    # resumes after its last committed chunk (run_solve removes them once written)
    s = run_solve(ctx.input_dir("episode"), ctx.input_dir("twin"), ctx.input_dir("retarget"),
                  ctx.out_dir, ctx.config, checkpoint=ctx.work_dir, progress=ctx.progress)
    s.pop("chunks", None)  # the manifest keeps numbers; the artifact's summary the chunks
    s.pop("preview", None)
    s.pop("config", None)
    return s


# v2: twin_depth.npz (the estimated depth, when not given); fits on stereo matches only
# v3: object_confidence/<name> per frame; tracking with a motion prior, re-acquisition,
#     flip hypotheses and confidence-weighted smoothing
TWIN = Stage(name="twin", version="3", run=_twin, config_section="twin",
             inputs=("episode", "ingest"))
# retarget v3: overlay.mp4 is an H.264 preview (was mp4v)
RETARGET = Stage(name="retarget", version="3", run=_retarget, config_section=("robot", "retarget"),
                 inputs=("episode", "ingest", "twin"))
# v3: the artifact holds the compiled scene (scene.mjb + scene.json) for render;
# v4: the warm start carried across chunks, poses read at the end of each control step;
# v5: a sample whose state turns non-finite (unstable physics) terminates there;
# v6: preview.mp4 is an H.264 preview (was mp4v);
# v7: rotation errors modulo half-turn symmetries too (the hammer: x2)
SOLVE = Stage(name="solve", version="7", run=_solve, config_section=("sim", "solve"),
              inputs=("episode", "twin", "retarget"))
