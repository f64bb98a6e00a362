"""The evaluate flow: a trained policy driving the robot hand closed loop in the synthetic
world, one task per trial (docs/policy.md "Evaluation").

    check the model ──► trial[seed S] ──► trial[seed S+1] ... ──► eval.json + grid.mp4
    (robot, columns)    (engine.policy.evaluate.run_trial:        + contact_sheet.png,
                         world, policy, success, tile video)      SR artifact

A trial that fails (an exception in its task) is recorded as a failed trial with its
error; the others go on. Artifacts: ``evaluate-progress`` (trials done, SR so far, ETA) and
``evaluate-sr`` (markdown: the SR with its Wilson 95 % interval, a row per trial, the
output files).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

from prefect import flow, get_run_logger, task
from prefect.artifacts import (create_markdown_artifact, create_progress_artifact,
                               update_progress_artifact)
from prefect.cache_policies import NO_CACHE
from pydantic import BaseModel, Field

from engine.config import load_config
from engine.policy.evaluate import (DEFAULT_SEED_START, EvalConfig, evaluation_record,
                                    finish_outputs, load_for_eval, run_trial, summarize)

__all__ = ["EvaluateParams", "evaluate", "listening", "sr_markdown", "trial"]

#: ``fn(done, total, message)`` listeners of flows run in this process (the CLI's lines).
_listeners: list[Callable[[int, int, str], None]] = []


@contextmanager
def listening(fn: Callable[[int, int, str], None]) -> Iterator[None]:
    """Call ``fn(done, total, message)`` after every trial of evaluate flows run in this
    process while the ``with`` block lasts."""
    _listeners.append(fn)
    try:
        yield
    finally:
        _listeners.remove(fn)


class EvaluateParams(BaseModel):
    """Parameters of :func:`evaluate` (the Prefect UI shows them as a form)."""

    model: str = Field(description="model folder written by the train flow")
    task: Literal["mustard", "drawer", "hammer", "flower"] = Field(  # engine.synth.TASKS
        description="task of the synthetic world")
    trials: int = Field(default=10, ge=1, description="trials (one seed each)")
    seed_start: int = Field(default=DEFAULT_SEED_START, ge=0, description="first seed "
                            "(default 2000: disjoint from the dev 0-4 and held-out "
                            "1000-1004 seeds of training data)")
    out: str | None = Field(default=None, description="output folder (default: "
                            "<model>-eval-<task>)")
    n_action_steps: int | None = Field(default=None, ge=1, description="actions executed "
                                       "per sampled chunk (default: the chunk length)")
    max_steps: int | None = Field(default=None, ge=1, description="control steps per "
                                  "trial (default: the human episode's length)")
    config: str | None = Field(default=None, description="YAML preset whose synth section "
                               "sizes the world (default: built-in)")
    overrides: list[str] = Field(default_factory=list, description="dotted overrides of "
                                 "the preset, e.g. synth.width=320")
    device: Literal["auto", "cpu", "cuda"] = Field(default="auto", description="auto: "
                                                   "CUDA for the policy when available")

    def eval_config(self) -> EvalConfig:
        return EvalConfig(n_action_steps=self.n_action_steps, max_steps=self.max_steps)

    def out_dir(self) -> Path:
        return Path(self.out) if self.out else \
            Path(f"{Path(self.model).resolve()}-eval-{self.task}")


@task(name="trial", task_run_name="trial[{task_name} seed {seed}]", cache_policy=NO_CACHE,
      persist_result=False)
def trial(model: str, task_name: str, seed: int, out: str, synth: Any, config: EvalConfig,
          device: str) -> dict[str, Any]:
    """One closed-loop trial (writes its tile video and row into ``out``)."""
    row = run_trial(model, task_name, seed, out, synth=synth, config=config, device=device)
    get_run_logger().info("seed %d: %s after %d steps (%.1f s)", seed,
                          "success" if row["success"] else "fail", row["steps"],
                          row["seconds"])
    return row


def sr_markdown(record: dict[str, Any]) -> str:
    """The ``evaluate-sr`` artifact: SR with its interval, one row per trial, the files."""
    task_name = record["task"]
    s = record["sr"][task_name]
    lo, hi = s["ci95"]
    lines = [f"# Closed-loop evaluation: {task_name}", "",
             f"- model: `{record['model']}`", f"- robot: {record['robot']} "
             f"({record['side']} hand), device {record['device']}",
             f"- seeds {record['seeds'][0]}..{record['seeds'][-1]}, "
             f"{record['seconds']} s ({record['seconds_per_trial']} s per trial)", "",
             "| task | SR | successes / trials | Wilson 95 % |", "|---|---:|---:|---|",
             f"| {task_name} | {s['sr']:.2f} | {s['successes']} / {s['trials']} | "
             f"[{lo:.2f}, {hi:.2f}] |", "",
             "| seed | success | steps | seconds | error |", "|---:|---|---:|---:|---|"]
    for r in record["trials"]:
        err = (r.get("error") or "").replace("|", "/")[:120]
        sec = "" if r.get("seconds") is None else f"{r['seconds']:.1f}"
        lines.append(f"| {r['seed']} | {'yes' if r['success'] else 'no'} | {r['steps']} | "
                     f"{sec} | {err} |")
    lines += ["", f"- grid video: `{record.get('grid')}`",
              f"- contact sheet: `{record.get('contact_sheet')}`",
              f"- JSON: `{record.get('json')}`"]
    return "\n".join(lines) + "\n"


@flow(name="evaluate")
def evaluate(params: EvaluateParams) -> dict[str, Any]:
    """Evaluate the model on ``trials`` seeds of ``task``; returns the eval.json record."""
    logger = get_run_logger()
    synth = load_config(params.config, params.overrides).synth
    config = params.eval_config()
    policy, robot, side = load_for_eval(params.model, params.device)  # bad model: fails here
    device, policy_config = str(policy.device), policy.config
    del policy  # each trial task loads its own copy
    out = params.out_dir()
    out.mkdir(parents=True, exist_ok=True)
    logger.info("evaluating %s on %d %s trials (seeds %d..), %s hand, into %s", params.model,
                params.trials, params.task, params.seed_start, robot.name, out)
    progress = create_progress_artifact(0.0, key="evaluate-progress",
                                        description=f"0/{params.trials} trials")
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for k in range(params.trials):
        seed = params.seed_start + k
        state = trial(params.model, params.task, seed, str(out), synth, config,
                      params.device, return_state=True)
        if state.is_completed():
            rows.append(state.result())
        else:  # recorded, not fatal
            rows.append(dict(seed=seed, task=params.task, success=False, steps=0, frames=0,
                             seconds=None, details=None,
                             error=str(state.message or state.name)))
            logger.warning("seed %d failed: %s", seed, rows[-1]["error"])
        eta = (time.perf_counter() - t0) / (k + 1) * (params.trials - k - 1)
        sr = summarize(rows)["sr"]
        message = (f"trial {k + 1}/{params.trials} seed {seed}: "
                   f"{'success' if rows[-1]['success'] else 'fail'}, SR {sr:.2f}, "
                   f"ETA {eta:.0f} s")
        for fn in list(_listeners):
            fn(k + 1, params.trials, message)
        try:
            update_progress_artifact(progress, 100.0 * (k + 1) / params.trials,
                                     description=message)
        except Exception as e:  # noqa: BLE001 - a lost API call must not stop the trials
            logger.warning("evaluate-progress artifact not updated: %s", e)
    record = evaluation_record(params.model, params.task, rows, robot=robot, side=side,
                               synth=synth, config=config, policy_config=policy_config,
                               device=device, seconds=time.perf_counter() - t0)
    record = finish_outputs(out, record, synth.fps, config)
    s = record["sr"][params.task]
    create_markdown_artifact(sr_markdown(record), key="evaluate-sr",
                             description=f"evaluate {params.task}: SR {s['sr']:.2f} "
                             f"({s['successes']}/{s['trials']})")
    return record

