"""Closed-loop evaluation of a trained policy in the synthetic world (docs/policy.md,
"Evaluation").

Per trial: a fresh :class:`~engine.sim.robot_world.RobotWorld` of (task, seed) — the
room, objects and egocentric camera of that seed's human episode, the robot at the start
pose — on a seed never used for training data (default 2000, 2001, ...: disjoint from
the suite's dev seeds 0–4 and held-out 1000–1004); then, receding horizon, until the
episode's length (the human episode's frame count, or ``max_steps``): render the frame,
resize it to the policy's ``image_size_px`` with :func:`~engine.store.frame_index.resize_rgb`
(as the training loader does), sample an action chunk from (frame, proprio), execute its
first ``n_action_steps`` actions, one per frame. Success is the task's own rule on the
recorded object trajectories. A trial that raises (the physics diverges under the
policy's actions) is recorded as a failure with its error.

Output folder::

    eval.json             format egoengine-eval v1: model, task, robot, config, seeds,
                          per-trial {seed, success, steps, frames, seconds, timings_s,
                          details (the task's success dict), error},
                          sr {successes, trials, sr, ci95 (Wilson)}, code version, device
    grid.mp4              the first ``grid_trials`` trials tiled (1x2, 2x2, 2x3 or 3x3),
                          each labelled with its seed and success / fail; shorter trials
                          hold their last frame
    contact_sheet.png     ``sheet_frames`` frames of each of those trials, one row each
    trials/seed-<S>.mp4   each trial's labelled tile video; trials/seed-<S>.json its row
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from engine.config import SynthConfig
from engine.errors import EgoEngineError

__all__ = ["EVAL_FORMAT", "EVAL_VERSION", "DEFAULT_SEED_START", "EvalConfig", "EvalError",
           "evaluate_policy", "policy_robot", "run_trial", "summarize", "wilson_interval",
           "write_contact_sheet", "write_grid"]

EVAL_FORMAT, EVAL_VERSION = "egoengine-eval", 1
#: First evaluation seed: disjoint from the suite's dev (0–4) and held-out (1000–1004) seeds.
DEFAULT_SEED_START = 2000
TRIALS_DIR, EVAL_JSON, GRID_MP4, SHEET_PNG = "trials", "eval.json", "grid.mp4", \
    "contact_sheet.png"
#: ``progress(done, total, message)``: trial k of N finished (stderr in the CLI).
Progress = Callable[[int, int, str], None]
GREEN, RED = (60, 220, 60), (235, 60, 60)


class EvalError(EgoEngineError, ValueError):
    """The model folder cannot be evaluated (other robot, unknown columns, bad config)."""


class EvalConfig(BaseModel):
    """How the policy is run and what is drawn. Sizes of the world are its SynthConfig."""

    model_config = ConfigDict(extra="forbid")

    n_action_steps: int | None = Field(default=None, ge=1, description="actions of each "
                                       "sampled chunk executed before sampling again "
                                       "(default: the policy's chunk_length)")
    max_steps: int | None = Field(default=None, ge=1, description="control steps per "
                                  "trial (default: the human episode's frames - 1)")
    inference_steps: int | None = Field(default=None, ge=1, description="Euler steps of "
                                        "sample() (default: the policy config's)")
    robot_base_distance_m: float = Field(default=0.6, gt=0, description="sim-frame "
                                         "alignment (the twin's TACO rule distance)")
    tile_width_px: int = Field(default=320, ge=16, description="width of one trial's tile "
                               "in the grid video and the contact sheet (even)")
    grid_trials: int = Field(default=9, ge=1, le=9, description="trials shown in the grid")
    sheet_frames: int = Field(default=6, ge=1, description="frames per trial in the "
                              "contact sheet")


# ---------------------------------------------------------------------- statistics
def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default ``z``)."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``{successes, trials, sr, ci95}`` of trial rows (an errored trial is a failure)."""
    n = len(rows)
    k = sum(1 for r in rows if r.get("success"))
    lo, hi = wilson_interval(k, n)
    return dict(successes=k, trials=n, sr=(k / n if n else None), ci95=[lo, hi])


# ---------------------------------------------------------------------- the robot
def policy_robot(stats: Any, where: str) -> tuple[Any, str]:
    """``(Embodiment, side)`` whose store columns are the policy's (``stats``: its
    NormStats); :class:`EvalError` naming ``where`` (the model folder) otherwise."""
    from engine.robots import get_robot, robot_names

    for name in robot_names():
        robot = get_robot(name)
        if robot.robot_type != stats.robot_type:
            continue
        for side in ("right", "left"):
            if (robot.proprio_names(side) == stats.proprio.names
                    and robot.action_names(side) == stats.action.names):
                return robot, side
        raise EvalError(f"{where}: the policy's proprio / action columns "
                        f"({stats.proprio.names[:2]}... {len(stats.proprio.names)}, "
                        f"{stats.action.names[:2]}... {len(stats.action.names)}) are not "
                        f"the {name} hand's of either side: it cannot drive the robot world")
    known = ", ".join(f"{get_robot(n).robot_type} ({n})" for n in robot_names())
    raise EvalError(f"{where}: the policy was trained for robot_type {stats.robot_type!r}, "
                    f"which no registered robot is (known: {known}): it cannot drive the "
                    "robot world")


def _code_version() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return rev or "unknown"


def load_for_eval(model_dir: str | os.PathLike[str], device: str = "auto") -> tuple[Any, Any, str]:
    """``(policy on the device, Embodiment, side)`` of a model folder; one clear error
    (naming the folder) when it is not a policy folder or its robot is not known."""
    from .io import load_policy
    from .train import resolve_device

    where = str(Path(model_dir))
    try:
        policy = load_policy(model_dir, map_location=resolve_device(device))
    except (FileNotFoundError, ValueError) as e:
        raise EvalError(f"{where}: not a loadable policy folder ({e})") from None
    robot, side = policy_robot(policy.stats, where)
    return policy, robot, side


# ---------------------------------------------------------------------- one trial
def _tile(rgb: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    tw = max(2, width - width % 2)
    th = max(2, int(round(h * tw / w / 2)) * 2)
    return cv2.resize(rgb, (tw, th), interpolation=cv2.INTER_AREA)


def run_trial(model: Any, task: str, seed: int, out_dir: str | os.PathLike[str], *,
              synth: SynthConfig | None = None, config: EvalConfig | None = None,
              device: str = "auto") -> dict[str, Any]:
    """One closed-loop trial of ``model`` (a model folder, or a ``(policy, robot, side)``
    from :func:`load_for_eval`) on (task, seed); writes ``trials/seed-<S>.mp4`` and
    ``.json`` into ``out_dir`` and returns the row ``{seed, task, success, steps, frames,
    seconds, timings_s (policy, physics, render), details, error}``. A trial whose physics diverges is a failure with its
    error; a model that does not fit the world raises (:class:`EvalError`)."""
    import torch

    from engine.episode import PreviewWriter
    from engine.episode.draw import put_label
    from engine.sim.robot_world import RobotWorld, RobotWorldError
    from engine.store.frame_index import resize_rgb

    cfg = config or EvalConfig()
    synth = synth or SynthConfig()
    where = str(model) if not isinstance(model, tuple) else "the policy"
    policy, robot, side = load_for_eval(model, device) if not isinstance(model, tuple) \
        else model
    t0 = time.perf_counter()
    tiles: list[np.ndarray] = []
    row: dict[str, Any] = dict(seed=int(seed), task=task, success=False, steps=0, frames=0,
                               seconds=None, details=None, error=None)
    chunk_len = policy.config.chunk_length
    n_exec = min(cfg.n_action_steps or chunk_len, chunk_len)
    size = tuple(policy.config.image_size_px)
    with RobotWorld(task, seed, synth, robot, side=side,
                    robot_base_distance_m=cfg.robot_base_distance_m) as world:
        stats = policy.stats
        try:
            world.check_columns(stats.robot_type, stats.proprio.names, stats.action.names,
                                where)
        except RobotWorldError as e:
            raise EvalError(str(e)) from None
        steps = cfg.max_steps or world.n_frames - 1
        gen = torch.Generator(device=policy.device).manual_seed(int(seed))
        queue: list[np.ndarray] = []
        spent = dict(policy=0.0, physics=0.0, render=0.0)
        clock = time.perf_counter()

        def lap(what: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            spent[what] += now - clock
            clock = now

        rgb = world.render()
        tiles.append(_tile(rgb, cfg.tile_width_px))
        lap("render")
        try:
            while world.frame < steps:
                if not queue:
                    obs = {"rgb": torch.from_numpy(np.ascontiguousarray(
                               resize_rgb(rgb, size)))[None],
                           "proprio": torch.from_numpy(world.proprio().astype(np.float32))[None]}
                    with torch.inference_mode():
                        chunk = policy.sample(obs, steps=cfg.inference_steps, generator=gen)
                    queue = list(chunk[0, :n_exec].double().cpu().numpy())
                    lap("policy")
                world.step(queue.pop(0))
                lap("physics")
                rgb = world.render()
                tiles.append(_tile(rgb, cfg.tile_width_px))
                lap("render")
        except RobotWorldError as e:
            row["error"] = str(e)
        row["timings_s"] = {k: round(v, 3) for k, v in spent.items()}
        row["steps"] = world.frame
        row["frames"] = world.frame + 1
        result = world.success()
        row["success"] = bool(result["success"]) and row["error"] is None
        row["details"] = _jsonable(result)
    row["seconds"] = round(time.perf_counter() - t0, 3)
    out = Path(out_dir) / TRIALS_DIR
    out.mkdir(parents=True, exist_ok=True)
    label = f"seed {seed}: {'success' if row['success'] else 'fail'}"
    colour = GREEN if row["success"] else RED
    th, tw = tiles[0].shape[:2]
    with PreviewWriter(out / f"seed-{seed}.mp4", synth.fps, tw, th) as vw:
        for k, tile in enumerate(tiles):
            tile = tile.copy()
            put_label(tile, label, (6, 16), rgb=colour, scale=0.45)
            put_label(tile, f"{task} t={k / synth.fps:4.1f}s", (6, th - 8), scale=0.4)
            vw.write(tile)
    (out / f"seed-{seed}.json").write_text(json.dumps(row, indent=2) + "\n")
    return row


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


# ---------------------------------------------------------------------- pictures
def _grid_shape(n: int) -> tuple[int, int]:
    """(rows, cols): 1x1, 1x2, 2x2 up to 4, 2x3 up to 6, 3x3 up to 9."""
    if n <= 2:
        return 1, n
    if n <= 4:
        return 2, 2
    if n <= 6:
        return 2, 3
    return 3, 3


def write_grid(videos: Sequence[str | os.PathLike[str]], path: str | os.PathLike[str],
               fps: float) -> int:
    """Tile the trial videos (same tile size) into one mp4 at ``path``; a shorter video
    holds its last frame, empty cells are black. Returns the frame count (the longest)."""
    from engine.episode import PreviewWriter, read_video

    clips = [read_video(v) for v in videos]
    if not clips:
        raise EvalError(f"{path}: no trial videos to tile")
    rows, cols = _grid_shape(len(clips))
    h, w = clips[0].shape[1:3]
    n = max(len(c) for c in clips)
    with PreviewWriter(path, fps, cols * w, rows * h) as vw:
        for t in range(n):
            frame = np.zeros((rows * h, cols * w, 3), np.uint8)
            for k, c in enumerate(clips):
                r, q = divmod(k, cols)
                frame[r * h:(r + 1) * h, q * w:(q + 1) * w] = c[min(t, len(c) - 1)][:h, :w]
            vw.write(frame)
    return n


def write_contact_sheet(videos: Sequence[str | os.PathLike[str]],
                        path: str | os.PathLike[str], frames: int = 6) -> None:
    """One row per trial video: ``frames`` frames evenly spaced from first to last (PNG)."""
    import cv2

    from engine.episode import read_video

    rows = []
    for v in videos:
        clip = read_video(v)
        idx = np.linspace(0, len(clip) - 1, frames).round().astype(int)
        rows.append(np.concatenate([clip[i] for i in idx], axis=1))
    if not rows:
        raise EvalError(f"{path}: no trial videos for the contact sheet")
    w = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 2), (0, w - r.shape[1]), (0, 0)))
                            for r in rows], axis=0)
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise EvalError(f"{path}: cannot write the contact sheet")


# ---------------------------------------------------------------------- the evaluation
def evaluation_record(model_dir: str | os.PathLike[str], task: str, rows: list[dict],
                      *, robot: Any, side: str, synth: SynthConfig, config: EvalConfig,
                      policy_config: Any, device: str, seconds: float) -> dict[str, Any]:
    """The ``eval.json`` object of finished trial rows."""
    return dict(
        format=EVAL_FORMAT, version=EVAL_VERSION, model=str(Path(model_dir).resolve()),
        task=task, robot=robot.name, robot_type=robot.robot_type, side=side,
        seeds=[r["seed"] for r in rows], trials=rows, sr={task: summarize(rows)},
        config=dict(eval=config.model_dump(mode="json"), synth=synth.model_dump(mode="json"),
                    n_action_steps=min(config.n_action_steps or policy_config.chunk_length,
                                       policy_config.chunk_length),
                    chunk_length=policy_config.chunk_length,
                    image_size_px=list(policy_config.image_size_px)),
        device=device, seconds=round(seconds, 2),
        seconds_per_trial=round(seconds / max(1, len(rows)), 2),
        eval_version=EVAL_VERSION, code_version=_code_version())


def finish_outputs(out_dir: str | os.PathLike[str], record: dict[str, Any], fps: float,
                   config: EvalConfig) -> dict[str, Any]:
    """Write the grid, the contact sheet (of the first ``grid_trials`` trials) and
    ``eval.json`` into ``out_dir``; returns the record with their paths."""
    out = Path(out_dir)
    videos = [out / TRIALS_DIR / f"seed-{r['seed']}.mp4" for r in record["trials"]]
    videos = [v for v in videos if v.is_file()][:config.grid_trials]
    record = dict(record)
    if videos:
        record["grid"] = str(out / GRID_MP4)
        record["grid_frames"] = write_grid(videos, out / GRID_MP4, fps)
        record["contact_sheet"] = str(out / SHEET_PNG)
        write_contact_sheet(videos, out / SHEET_PNG, config.sheet_frames)
    tmp = out / f".{EVAL_JSON}.tmp"
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, out / EVAL_JSON)
    record["json"] = str(out / EVAL_JSON)
    return record


def _stderr_progress(done: int, total: int, message: str) -> None:
    print(f"[evaluate] {message}", file=sys.stderr, flush=True)


def evaluate_policy(model_dir: str | os.PathLike[str], task: str, trials: int = 10,
                    seed_start: int = DEFAULT_SEED_START, out_dir: str | os.PathLike[str]
                    | None = None, *, synth: SynthConfig | None = None,
                    config: EvalConfig | None = None, device: str = "auto",
                    progress: Progress | None = _stderr_progress) -> dict[str, Any]:
    """Evaluate the policy of ``model_dir`` for ``trials`` trials of ``task`` on seeds
    ``seed_start, seed_start + 1, ...``; writes the output folder (default
    ``<model_dir>-eval-<task>``) and returns the ``eval.json`` record (plus the paths).
    Progress ("trial k/N ... ETA") goes to ``progress`` (stderr by default)."""
    from engine.synth.tasks import TASKS

    if task not in TASKS:
        raise EvalError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    if trials < 1:
        raise EvalError(f"trials must be >= 1, got {trials}")
    cfg = config or EvalConfig()
    synth = synth or SynthConfig()
    out = Path(out_dir) if out_dir is not None else \
        Path(f"{Path(model_dir).resolve()}-eval-{task}")
    loaded = load_for_eval(model_dir, device)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    for k in range(trials):
        seed = seed_start + k
        row = run_trial(loaded, task, seed, out, synth=synth, config=cfg, device=device)
        rows.append(row)
        if progress:
            el = time.perf_counter() - t0
            eta = el / (k + 1) * (trials - k - 1)
            progress(k + 1, trials, f"trial {k + 1}/{trials} seed {seed}: "
                     f"{'success' if row['success'] else 'fail'} ({row['steps']} steps, "
                     f"{row['seconds']:.1f} s), SR {summarize(rows)['sr']:.2f}, "
                     f"ETA {eta:.0f} s")
    policy = loaded[0]
    record = evaluation_record(model_dir, task, rows, robot=loaded[1], side=loaded[2],
                               synth=synth, config=cfg, policy_config=policy.config,
                               device=str(policy.device), seconds=time.perf_counter() - t0)
    return finish_outputs(out, record, synth.fps, cfg)
