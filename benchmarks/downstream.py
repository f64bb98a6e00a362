"""The downstream ablation (issue #21 item 4, paper Tab. "ablation"): from the same human
videos per task, build the training sets (``engine.policy.sources``: human, visual, action,
full), train the same policy on each (``engine.policy.train.train_policy``, one policy per
source and task), evaluate each closed loop in the synthetic world
(``engine.policy.evaluate.evaluate_policy``) and write ``{source: {task: sr}}``.

Pipeline, every step reused when its output is there (re-running continues)::

    synthesize <task>_<seed> ──► convert (the convert flow's stages through
    (ROOT/episodes/)              engine.pipeline.run_stage; store + artifacts in ROOT/work)
        ──► source stores ROOT/sources/<source> ──► train ROOT/models/<source>/<task>
        ──► evaluate (trials from --eval-seed-start, never a training seed)

Training data: seeds ``--seed-start`` .. ``+ --demos - 1`` per task (default 0..), all the
converted episodes of the task (``--success-only``: only those the solver made succeed; the
solve's success is the episode's ``sr`` in every source store, so each source trains on the
same episodes). Evaluation seeds start at ``--eval-seed-start`` (default 2000: disjoint from
the training seeds and from the suite's dev 0-4 / held-out 1000-1004).

    # the first measurement (GPU host; MPC, 20 demos of mustard and drawer, 20 trials):
    python benchmarks/downstream.py --root benchmarks/.downstream --tasks mustard,drawer \
        --demos 20 --steps 3000 --trials 20 --device auto --jobs 8 \
        --json benchmarks/results/downstream.json
    # a smoke run (Replay, tiny policy, --workers 0: 2-3.5 min on the shared 2-core box):
    python benchmarks/downstream.py --root /tmp/ds --tasks mustard --demos 2 --steps 3 \
        --trials 1 --tiny --width 96 --height 72 --seconds 5.7 --mode replay --workers 0 \
        --json /tmp/ds/downstream.json

Policy config: ``--policy-config`` (YAML) and ``--policy key=value`` overrides; ``--tiny``
is the test-size policy (32x32 frames, one-layer transformers). Convert config:
``--config`` (YAML) and ``--override key=value`` (``--mode`` is ``solve.mode``); the
setting (``--setting given|real_camera``) picks benchmarks/suite.py's episode config and,
for real_camera, configs/real_camera.yaml for the conversion.

JSON: ``{"sr": {source: {task: sr | null}}, "trials", "demos_per_task": {task: n},
"train_seeds": {task: [...]}, "eval_seed_start", "setting", "sources": {source: {...}},
"runs": [{source, task, model, episodes, train: {...}, evaluation: {...} | null}],
"evaluation": "ok" | why not, "meta": {...}}``. Exit code 0, or 2 when
``engine.policy.evaluate`` is not there yet (the models are trained, ``sr`` is null).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.suite import REAL_CAMERA_PRESET, SETTINGS, setting_config  # noqa: E402

#: Exit code when the closed-loop evaluation is not available (models trained, no SR).
EXIT_NO_EVALUATION = 2
DEFAULT_SOURCES = ("human", "visual", "action", "full")
#: the test-size policy (tests/test_train.py's TINY)
TINY_POLICY = dict(image_size_px=[32, 32], visual_tokens=4, proprio_tokens=4, context_tokens=2,
                   hidden_dim=32, heads=2, mlp_ratio=2.0, encoder_layers=1, decoder_layers=1,
                   dropout=0.1, chunk_length=4, lr=3e-3, batch_size=4)
#: the convert overrides that skip previews and truth metrics (the data are the same)
QUIET = ("solve.preview=false", "retarget.overlay_video=false", "visual.preview=false",
         "visual.measure=false")


def _log(message: str) -> None:
    print(f"downstream: {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- episodes
def make_episode(root: Path, task: str, seed: int, setting: str, width: int, height: int,
                 seconds: float | None) -> Path:
    """The synthetic human episode ``ROOT/episodes/<task>_<seed>`` (made once)."""
    import shutil

    from engine.synth.generate import synthesize

    folder = root / "episodes" / f"{task}_{seed}"
    if (folder / "episode.json").is_file():
        return folder
    tmp = folder.with_name(folder.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    synthesize(task, seed, tmp, setting_config(setting, width, height).synth, seconds=seconds)
    tmp.rename(folder)
    return folder


def convert_config(setting: str, config: str | None, overrides: Sequence[str]) -> Any:
    """The EngineConfig the episodes are converted with: ``config`` (default: the
    real-camera preset for that setting, the built-in defaults otherwise) + overrides."""
    from engine.config import load_config

    preset = config or (str(REAL_CAMERA_PRESET) if setting == "real_camera" else None)
    return load_config(preset, [*QUIET, *overrides])


def convert_episode(episode: str, work: str, setting: str, config: str | None,
                    overrides: Sequence[str]) -> dict[str, Any]:
    """The convert flow's chain (ingest, twin, retarget, solve, render, commit) on one
    episode through :func:`engine.pipeline.run_stage`, artifacts and store in ``work``
    (cached stages are reused); returns ``{"episode", "sr", "cached", "seconds"}``."""
    from engine.pipeline import COMMIT, INGEST, RENDER, RETARGET, SOLVE, TWIN, run_stage
    from engine.store.artifacts import ArtifactStore

    cfg = convert_config(setting, config, overrides)
    artifacts = ArtifactStore(work)
    outputs: dict[str, Any] = {"episode": episode}
    t0, cached_all = time.perf_counter(), True
    for stage in (INGEST, TWIN, RETARGET, SOLVE, RENDER, COMMIT):
        manifest, cached = run_stage(stage, {n: outputs[n] for n in stage.inputs}, cfg,
                                     artifacts)
        outputs[stage.name] = manifest
        cached_all &= cached
    s = outputs["commit"]["summary"]
    return {"episode": s["episode"], "task": outputs["ingest"]["summary"]["task"],
            "path": episode, "sr": s["sr"], "cached": cached_all,
            "seconds": round(time.perf_counter() - t0, 2)}


def convert_all(episodes: Sequence[Path], work: Path, setting: str, config: str | None,
                overrides: Sequence[str], jobs: int) -> list[dict[str, Any]]:
    """:func:`convert_episode` on each episode, ``jobs`` processes at a time."""
    from engine.store.store import DatasetStore

    DatasetStore(work, create=True)
    args = [(str(e.resolve()), str(work.resolve()), setting, config, list(overrides))
            for e in episodes]
    rows: list[dict[str, Any]] = []
    if jobs <= 1:
        for a in args:
            rows.append(convert_episode(*a))
            _log(f"converted {rows[-1]['episode']}: sr {rows[-1]['sr']}, "
                 f"{'cached' if rows[-1]['cached'] else str(rows[-1]['seconds']) + ' s'}")
        return rows
    import multiprocessing as mp

    # spawn: the parent has MuJoCo (and maybe JAX) loaded, which a fork would copy mid-state
    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
        for row in pool.map(convert_episode, *zip(*args)):
            rows.append(row)
            _log(f"converted {row['episode']}: sr {row['sr']}")
    return rows


# ---------------------------------------------------------------------------- evaluation
def load_evaluator() -> tuple[Callable[..., Any] | None, str]:
    """``(evaluate_policy, "ok")``, or ``(None, why)`` while ``engine.policy.evaluate`` is
    not there (the seam: imported lazily, nothing else of the benchmark needs it)."""
    try:
        from engine.policy.evaluate import evaluate_policy
    except ModuleNotFoundError as e:
        if e.name not in ("engine.policy.evaluate",):
            raise
        return None, ("engine.policy.evaluate is not available yet: the models are trained, "
                      "no closed-loop SR")
    return evaluate_policy, "ok"


def success_rate(result: Any, task: str) -> float:
    """The SR of one ``evaluate_policy`` result: the share of its per-trial ``success``
    (``result["trials"]``), else a reported ``sr`` (top level, or under ``per_task`` /
    ``tasks`` by task). A result with neither is a ValueError naming its keys."""
    if isinstance(result, (str, os.PathLike)):
        result = json.loads(Path(result).read_text())
    trials = result.get("trials") if isinstance(result, dict) else None
    if isinstance(trials, list) and trials and all(isinstance(t, dict) and "success" in t
                                                   for t in trials):
        return sum(bool(t["success"]) for t in trials) / len(trials)
    for table in ("per_task", "tasks"):
        entry = result.get(table, {}).get(task) if isinstance(result, dict) else None
        if isinstance(entry, dict) and isinstance(entry.get("sr"), (int, float)):
            return float(entry["sr"])
    if isinstance(result, dict) and isinstance(result.get("sr"), (int, float)):
        return float(result["sr"])
    keys = sorted(result) if isinstance(result, dict) else type(result).__name__
    raise ValueError(f"evaluate_policy's result for {task} has no per-trial success and no "
                     f"sr (keys: {keys})")


# ---------------------------------------------------------------------------- the run
def policy_config(path: str | None, overrides: Sequence[str], tiny: bool) -> Any:
    from engine.policy.train import load_policy_config

    base = [f"{k}={json.dumps(v)}" for k, v in TINY_POLICY.items()] if tiny else []
    return load_policy_config(path, [*base, *overrides])


def run(a: argparse.Namespace) -> tuple[dict[str, Any], int]:
    """The whole benchmark; ``(record, exit code)``."""
    from engine.policy.sources import build_source_stores
    from engine.policy.train import EpisodeSelection, train_policy
    from engine.store.store import DatasetStore

    root = Path(a.root).resolve()
    tasks = [t for t in a.tasks.split(",") if t]
    sources = [s for s in a.sources.split(",") if s]
    seeds = list(range(a.seed_start, a.seed_start + a.demos))
    overrides = [*a.override, *([f"solve.mode={a.mode}"] if a.mode else [])]
    t0 = time.perf_counter()
    if a.store:  # converted already: its committed episodes of the tasks
        store = Path(a.store).resolve()
        work = Path(a.work).resolve() if a.work else store
        converted = [{"episode": e.id, "task": e.task, "sr": e.sr, "cached": True}
                     for e in DatasetStore(store, read_only=True).episodes() if e.task in tasks]
        if not converted:
            raise SystemExit(f"--store {store}: no committed episode of {', '.join(tasks)}")
        seeds = []
    else:
        if a.eval_seed_start < a.seed_start + a.demos and \
                a.eval_seed_start + a.trials > a.seed_start:
            raise SystemExit(f"--eval-seed-start {a.eval_seed_start}: the evaluation seeds "
                             f"overlap the training seeds {seeds[0]}-{seeds[-1]}")
        episodes = [make_episode(root, t, s, a.setting, a.width, a.height, a.seconds)
                    for t in tasks for s in seeds]
        _log(f"{len(episodes)} episodes in {root / 'episodes'}")
        store = work = root / "work"
        converted = convert_all(episodes, work, a.setting, a.config, overrides, a.jobs)
    ids = [r["episode"] for r in converted]
    built = build_source_stores(store, root / "sources", sources, work=work,
                                episode_ids=ids)
    _log("source stores: " + ", ".join(f"{s} ({len(b['written'])} written, "
                                        f"{len(b['skipped'])} kept)" for s, b in built.items()))
    config = policy_config(a.policy_config, a.policy, a.tiny)
    evaluate, why = load_evaluator()
    if evaluate is None:
        _log(why)
    sr: dict[str, dict[str, float | None]] = {s: {} for s in sources}
    runs: list[dict[str, Any]] = []
    for source in sources:
        for task in tasks:
            selection = EpisodeSelection(task=task, success_only=a.success_only,
                                         episodes=ids)
            model = root / "models" / source / task
            summary = train_policy(built[source]["store"], model, config, selection,
                                   steps=a.steps, batch_size=a.batch_size,
                                   checkpoint_every=a.checkpoint_every, device=a.device,
                                   num_workers=a.workers)
            _log(f"trained {source}/{task}: {len(summary['episodes'])} episodes, "
                 f"{summary['steps']} steps, loss {summary['final_loss']:.4f}"
                 f"{' (cached)' if summary.get('cached') else ''}")
            row: dict[str, Any] = {"source": source, "task": task, "model": str(model),
                                   "episodes": summary["episodes"], "train": summary,
                                   "evaluation": None}
            sr[source][task] = None
            if evaluate is not None:
                result = evaluate(str(model), task, a.trials, a.eval_seed_start)
                sr[source][task] = success_rate(result, task)
                row["evaluation"] = result
                _log(f"evaluated {source}/{task}: SR {sr[source][task]:.2f} over "
                     f"{a.trials} trials")
            runs.append(row)
    by_task = {t: [r for r in converted if r["task"] == t] for t in tasks}
    record = {
        "sr": sr, "trials": a.trials,
        "demos_per_task": {t: len(v) for t, v in by_task.items()},
        "demos_succeeded_per_task": {t: sum(1 for r in v if r["sr"] == 1.0)
                                     for t, v in by_task.items()},
        "success_only": a.success_only,
        "train_seeds": {t: seeds for t in tasks} if seeds else None,
        "train_episodes": {t: [r["episode"] for r in v] for t, v in by_task.items()},
        "converted_store": str(store), "eval_seed_start": a.eval_seed_start,
        "setting": a.setting, "steps": a.steps, "policy": config.model_dump(mode="json"),
        "convert_overrides": overrides, "convert_config": a.config,
        "sources": built, "converted": converted, "runs": runs, "evaluation": why,
        "meta": {"host": platform.node(), "python": platform.python_version(),
                 "cpu_count": os.cpu_count(), "argv": sys.argv[1:],
                 "wall_s": round(time.perf_counter() - t0, 1)},
    }
    return record, (0 if evaluate is not None else EXIT_NO_EVALUATION)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="folder for episodes, work, sources, models")
    ap.add_argument("--tasks", default="mustard,drawer")
    ap.add_argument("--store", default=None, help="an already converted store: its "
                    "committed episodes of --tasks are the training data (no synthesis, "
                    "no conversion; --demos, --seed-start and the convert options unused)")
    ap.add_argument("--work", default=None, help="with --store: the convert flow's work "
                    "folder (its stage artifacts; default the store folder)")
    ap.add_argument("--demos", type=int, default=20, help="training episodes per task")
    ap.add_argument("--seed-start", type=int, default=0, help="first training seed")
    ap.add_argument("--sources", default=",".join(DEFAULT_SOURCES))
    ap.add_argument("--setting", choices=SETTINGS, default="given")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--seconds", type=float, default=None, help="episode length (default: "
                    "the task's)")
    ap.add_argument("--config", default=None, help="convert config YAML")
    ap.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                    help="convert config override (repeatable)")
    ap.add_argument("--mode", default=None, help="solve.mode (default: the config's)")
    ap.add_argument("--jobs", type=int, default=1, help="episodes converted at once")
    ap.add_argument("--success-only", action="store_true",
                    help="train only on episodes the solver made succeed")
    ap.add_argument("--policy-config", default=None, help="PolicyConfig YAML")
    ap.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE",
                    help="policy config override (repeatable)")
    ap.add_argument("--tiny", action="store_true", help="the test-size policy")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--checkpoint-every", type=int, default=500)
    ap.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers")
    ap.add_argument("--trials", type=int, default=20, help="evaluation trials per task")
    ap.add_argument("--eval-seed-start", type=int, default=2000)
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)
    record, code = run(a)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=2, default=str) + "\n")
    print(json.dumps({"sr": record["sr"], "trials": record["trials"],
                      "demos_per_task": record["demos_per_task"],
                      "evaluation": record["evaluation"]}, indent=2))
    if code == EXIT_NO_EVALUATION:
        _log(f"stopped after training (exit {code}): {record['evaluation']}; wrote {out}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
