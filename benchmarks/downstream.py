"""The downstream ablation (issue #21 item 4, paper Tab. "ablation"): from the same human
videos per task, build the training sets (``engine.policy.sources``: human, visual, action,
full, expert), train the same policy on each (``engine.policy.train.train_policy``, one
policy per source, task and demos count), evaluate each closed loop in the synthetic world
(``engine.policy.evaluate.evaluate_policy``, its ``eval.json``) and write
``{source: {task: sr}}`` with binomial 95 % intervals, the gaps between sources, and the
sample-efficiency curve (SR vs demos per task) of full vs expert.

Pipeline, every step reused when its output is there (re-running continues)::

    synthesize <task>_<seed> ──► convert (the convert flow's stages through
    (ROOT/episodes/)              engine.pipeline.run_stage; store + artifacts in ROOT/work)
        ──► source stores ROOT/sources/<source>
        ──► train ROOT/models/<source>/<task>-<n>demos (the first n episodes of the task)
        ──► evaluate ROOT/models/<source>/<task>-<n>demos-eval-<task>/eval.json (trials from
            --eval-seed-start, never a training seed; the world of the training episodes'
            synth config, cut at their frame count)

Training data: seeds ``--seed-start`` .. ``+ max(--demos) - 1`` per task (default 0..), all
the converted episodes of the task (``--success-only``: only those the solver made succeed;
the solve's success is the episode's ``sr`` in every source store, so each source trains on
the same episodes). ``--demos 5 10 20``: the table (``--sources``) at 20, the curve
(``--curve-sources``, default full,expert, on ``--curve-tasks``, default the first two
tasks) at 5, 10 and 20 — a count trains on the task's first n episodes by seed. Evaluation
seeds start at ``--eval-seed-start`` (default 2000: disjoint from the training seeds and
from the suite's dev 0-4 / held-out 1000-1004).

Intervals: an SR's is the Wilson score 95 % interval (evaluate's); a gap between two
sources on the same (task, demos), ``sr_a - sr_b``, gets Newcombe's hybrid score interval
(1998, method 10: from the two Wilson intervals, independent samples).

    # the full-size run (GPU host; MPC, 20 demos of mustard and drawer, 20 trials, curve):
    python benchmarks/downstream.py --root benchmarks/.downstream --tasks mustard,drawer \
        --demos 5 10 20 --steps 3000 --trials 20 --device auto --jobs 8 \
        --plots docs/images/downstream --json benchmarks/results/downstream.json
    # the smoke run (Replay, tiny policy, one thread; 16 min on the shared 2-core box,
    # docs/benchmarks.md "Downstream ablation"):
    python benchmarks/downstream.py --root /tmp/ds_smoke --tasks mustard --demos 1 3 \
        --steps 200 --trials 3 --tiny --width 96 --height 72 --seconds 5.7 --mode replay \
        --workers 0 --device cpu --threads 1 --plots docs/images/downstream_smoke \
        --json benchmarks/results/downstream_smoke.json

Policy config: ``--policy-config`` (YAML) and ``--policy key=value`` overrides; ``--tiny``
is the test-size policy (32x32 frames, one-layer transformers). Convert config:
``--config`` (YAML) and ``--override key=value`` (``--mode`` is ``solve.mode``); the
setting (``--setting given|real_camera``) picks benchmarks/suite.py's episode config and,
for real_camera, configs/real_camera.yaml for the conversion.

JSON: ``{"sr": {source: {task: sr | null}} (largest demos), "results": [{source, task,
demos, episodes, successes, trials, sr, ci95, model}], "gaps": [{task, demos, a, b, gap,
ci95}], "full_over_expert": {task: ratio}, "curve": {source: {task: {demos: {sr,
successes, trials, ci95}}}} | null, "trials", "demos", "demos_per_task", "train_seeds",
"eval_seeds", "setting", "sources": {source: {...}}, "runs": [... + train, evaluation],
"evaluation": "ok" | why not, "meta": {host, argv, started, wall_s, timings}}``; ``--plots
PREFIX``: ``PREFIX_sr.png`` (bars with whiskers) and ``PREFIX_curve.png`` (OpenCV). Exit
code 0, or 2 when ``engine.policy.evaluate`` is not there (the models are trained, ``sr`` is
null).
"""

from __future__ import annotations

import argparse
import json
import math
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
DEFAULT_SOURCES = ("human", "visual", "action", "full", "expert")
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


def success_rate(result: Any, task: str) -> dict[str, Any]:
    """``{successes, trials, sr, ci95}`` of one ``evaluate_policy`` result: its record
    (format ``egoengine-eval`` v1, the ``eval.json`` object, or the path of that file):
    ``sr[task]``, checked against its per-trial ``success`` rows. Anything else is a
    ValueError naming what it is."""
    from engine.policy.evaluate import EVAL_FORMAT, EVAL_VERSION

    where = "evaluate_policy's result"
    if isinstance(result, (str, os.PathLike)):
        where = str(result)
        result = json.loads(Path(result).read_text())
    if not isinstance(result, dict) or result.get("format") != EVAL_FORMAT or \
            result.get("version") != EVAL_VERSION:
        fmt = (result.get("format"), result.get("version")) if isinstance(result, dict) \
            else type(result).__name__
        raise ValueError(f"{where}: not {EVAL_FORMAT} v{EVAL_VERSION} ({fmt})")
    entry = result.get("sr", {}).get(task)
    rows = result.get("trials")
    if not isinstance(entry, dict) or not isinstance(rows, list):
        raise ValueError(f"{where}: no sr[{task!r}] / trials (task {result.get('task')!r})")
    k, n = int(entry["successes"]), int(entry["trials"])
    if n != len(rows) or k != sum(1 for r in rows if r.get("success")):
        raise ValueError(f"{where}: sr[{task!r}] ({k}/{n}) disagrees with its trial rows")
    return {"successes": k, "trials": n, "sr": k / n if n else None,
            "ci95": [round(float(x), 4) for x in entry["ci95"]]}


# ---------------------------------------------------------------------------- statistics
def wilson(successes: int, trials: int) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion (evaluate's own)."""
    from engine.policy.evaluate import wilson_interval

    return wilson_interval(successes, trials)


def gap_interval(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """95 % interval of p1 - p2 for two independent binomial proportions: Newcombe's
    hybrid score interval (Newcombe 1998, method 10) from the two Wilson intervals."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson(k1, n1)
    l2, u2 = wilson(k2, n2)
    d = p1 - p2
    lo = d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    hi = d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return max(-1.0, lo), min(1.0, hi)


def gaps(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every pair of sources evaluated on the same (task, demos): ``gap = sr_a - sr_b`` with
    its Newcombe 95 % interval (a listed before b in the order the sources were run)."""
    out = []
    keys = sorted({(r["task"], r["demos"]) for r in results},
                  key=lambda x: (x[0], x[1]))
    for task, n in keys:
        rows = [r for r in results if (r["task"], r["demos"]) == (task, n)
                and r.get("trials")]
        for i, a in enumerate(rows):
            for b in rows[i + 1:]:
                lo, hi = gap_interval(a["successes"], a["trials"], b["successes"],
                                      b["trials"])
                out.append({"task": task, "demos": n, "a": a["source"], "b": b["source"],
                            "gap": round(a["sr"] - b["sr"], 4),
                            "ci95": [round(lo, 4), round(hi, 4)]})
    return out


# ---------------------------------------------------------------------------- plots
#: BGR colours of the sources in the plots
COLOURS = {"human": (120, 120, 120), "visual": (200, 150, 60), "action": (60, 160, 230),
           "full": (40, 40, 200), "expert": (60, 150, 40)}


def _png(img: Any, path: Path) -> None:
    import cv2

    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: could not encode the plot")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png.tobytes())


def plot_sr(results: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """Bars of SR per task (groups) and source (colours) with their Wilson 95 % whiskers
    (PNG 720x400, OpenCV: matplotlib is not a dependency)."""
    import cv2
    import numpy as np

    tasks = list(dict.fromkeys(r["task"] for r in results))
    sources = list(dict.fromkeys(r["source"] for r in results))
    w, h, left, right, top, bottom = 720, 400, 60, 130, 36, 40
    img = np.full((h, w, 3), 255, np.uint8)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    ph = h - top - bottom
    y = lambda v: int(round(top + (1.0 - v) * ph))  # noqa: E731
    for v in (0.0, 0.25, 0.5, 0.75, 1.0):
        cv2.line(img, (left, y(v)), (w - right, y(v)), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.2f}", (10, y(v) + 4), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (w - right, h - bottom), black, 1)
    group = (w - left - right) / max(1, len(tasks))
    bar = group * 0.8 / max(1, len(sources))
    for ti, task in enumerate(tasks):
        x0 = left + ti * group + group * 0.1
        cv2.putText(img, task, (int(x0), h - bottom + 18), font, 0.45, black, 1, cv2.LINE_AA)
        for si, src in enumerate(sources):
            r = next((r for r in results if r["task"] == task and r["source"] == src), None)
            if r is None or r.get("sr") is None:
                continue
            xa, xb = int(x0 + si * bar), int(x0 + (si + 1) * bar) - 2
            cv2.rectangle(img, (xa, y(r["sr"])), (xb, y(0.0)), COLOURS.get(src, black), -1)
            lo, hi = r["ci95"]
            xm = (xa + xb) // 2
            cv2.line(img, (xm, y(lo)), (xm, y(hi)), black, 1, cv2.LINE_AA)
            for v in (lo, hi):
                cv2.line(img, (xm - 3, y(v)), (xm + 3, y(v)), black, 1)
    for si, src in enumerate(sources):
        yy = top + 10 + 20 * si
        cv2.rectangle(img, (w - right + 12, yy - 8), (w - right + 24, yy + 2),
                      COLOURS.get(src, black), -1)
        cv2.putText(img, src, (w - right + 30, yy + 2), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 22), font, 0.5, black, 1, cv2.LINE_AA)
    _png(img, path)


def plot_curve(results: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """SR vs demos per task (one panel per task), a line per source with Wilson 95 %
    whiskers: the sample-efficiency curve (PNG, OpenCV)."""
    import cv2
    import numpy as np

    tasks = list(dict.fromkeys(r["task"] for r in results))
    sources = list(dict.fromkeys(r["source"] for r in results))
    demos = sorted({r["demos"] for r in results})
    pw, h, left, top, bottom, legend = 360, 380, 50, 40, 50, 110
    w = left + len(tasks) * pw + legend
    img = np.full((h, w, 3), 255, np.uint8)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    ph = h - top - bottom
    y = lambda v: int(round(top + (1.0 - v) * ph))  # noqa: E731
    for ti, task in enumerate(tasks):
        xl, xr = left + ti * pw + 10, left + (ti + 1) * pw - 20
        x = lambda n: int(round(xl + (demos.index(n) + 0.5) / len(demos) * (xr - xl)))  # noqa: E731,B023
        cv2.rectangle(img, (xl, top), (xr, h - bottom), black, 1)
        for v in (0.0, 0.5, 1.0):
            cv2.line(img, (xl, y(v)), (xr, y(v)), (225, 225, 225), 1)
            if ti == 0:
                cv2.putText(img, f"{v:.1f}", (12, y(v) + 4), font, 0.4, black, 1,
                            cv2.LINE_AA)
        for n in demos:
            cv2.putText(img, str(n), (x(n) - 6, h - bottom + 16), font, 0.4, black, 1,
                        cv2.LINE_AA)
        cv2.putText(img, f"{task}: SR vs demos", (xl, top - 8), font, 0.45, black, 1,
                    cv2.LINE_AA)
        for si, src in enumerate(sources):
            pts = sorted(((r["demos"], r) for r in results if r["task"] == task
                          and r["source"] == src and r.get("sr") is not None),
                         key=lambda x: x[0])
            col = COLOURS.get(src, black)
            dx = 4 * si - 2 * (len(sources) - 1)  # whiskers side by side
            line = np.array([[x(n) + dx, y(r["sr"])] for n, r in pts], np.int32)
            if len(line) > 1:
                cv2.polylines(img, [line.reshape(-1, 1, 2)], False, col, 2, cv2.LINE_AA)
            for n, r in pts:
                cv2.circle(img, (x(n) + dx, y(r["sr"])), 4, col, -1, cv2.LINE_AA)
                lo, hi = r["ci95"]
                cv2.line(img, (x(n) + dx, y(lo)), (x(n) + dx, y(hi)), col, 1, cv2.LINE_AA)
    cv2.putText(img, "demos per task", (left + 10, h - 14), font, 0.45, black, 1, cv2.LINE_AA)
    for si, src in enumerate(sources):
        yy = top + 10 + 20 * si
        cv2.line(img, (w - legend + 8, yy - 3), (w - legend + 28, yy - 3),
                 COLOURS.get(src, black), 2)
        cv2.putText(img, src, (w - legend + 34, yy + 2), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 16), font, 0.45, black, 1, cv2.LINE_AA)
    _png(img, path)


def markdown_table(record: dict[str, Any]) -> str:
    """The SR table (one row per source, a column per task: SR, k/n, Wilson 95 %) and the
    gaps at the largest demos count, as markdown (docs/benchmarks.md)."""
    rows = [r for r in record["results"] if r["table"]]
    n_max = {(r["task"], r["demos"]) for r in rows}
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    lines = ["| source | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for src in dict.fromkeys(r["source"] for r in rows):
        cells = []
        for t in tasks:
            r = next((r for r in rows if r["source"] == src and r["task"] == t), None)
            cells.append("" if r is None or r.get("sr") is None else
                         f"{r['sr']:.2f} ({r['successes']}/{r['trials']}, "
                         f"[{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}])")
        lines.append(f"| {src} | " + " | ".join(cells) + " |")
    g = [x for x in record["gaps"] if (x["task"], x["demos"]) in n_max]
    if g:
        lines += ["", "| task | gap | SR difference | Newcombe 95 % |", "|---|---|---:|---|"]
        lines += [f"| {x['task']} | {x['a']} − {x['b']} | {x['gap']:+.2f} | "
                  f"[{x['ci95'][0]:+.2f}, {x['ci95'][1]:+.2f}] |" for x in g]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the run
def policy_config(path: str | None, overrides: Sequence[str], tiny: bool) -> Any:
    from engine.policy.train import load_policy_config

    base = [f"{k}={json.dumps(v)}" for k, v in TINY_POLICY.items()] if tiny else []
    return load_policy_config(path, [*base, *overrides])


def episode_synth(store: Path, episode_id: str, fallback: Any) -> Any:
    """The SynthConfig a converted synthetic episode was made with (its folder's
    ``episode.json`` ``extra.synth_config``), else ``fallback``: the evaluation world then
    has the training data's camera, image size and room."""
    from engine.config import SynthConfig
    from engine.episode import read_episode
    from engine.store.store import DatasetStore

    folder = DatasetStore(store, read_only=True).open_episode(episode_id).provenance.get(
        "source_path")
    try:
        extra = read_episode(Path(str(folder)), validate=False).meta.extra or {}
    except Exception:  # noqa: BLE001 - a moved folder: the setting's config
        return fallback
    return SynthConfig(**extra["synth_config"]) if "synth_config" in extra else fallback


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())


def _seed_order(episode_id: str) -> tuple[str, int, str]:
    """Sort key of episode ids ``<task>_seed<S>``: by task, then the seed as a number."""
    head, _, tail = episode_id.rpartition("_seed")
    return (head, int(tail), "") if head and tail.isdigit() else (episode_id, -1, episode_id)


def _evaluated(out: Path, model: Path, task: str, trials: int, seed_start: int) -> Any:
    """The earlier ``eval.json`` of ``model`` in ``out`` when it is newer than the weights
    and has the same trials (re-running continues), else None."""
    p, weights = out / "eval.json", model / "model.safetensors"
    if not p.is_file() or not weights.is_file() or p.stat().st_mtime < weights.stat().st_mtime:
        return None
    try:
        r = json.loads(p.read_text())
    except ValueError:
        return None
    ok = r.get("task") == task and r.get("seeds") == list(range(seed_start, seed_start + trials))
    return r if ok else None


def run(a: argparse.Namespace) -> tuple[dict[str, Any], int]:
    """The whole benchmark; ``(record, exit code)``."""
    from engine.policy.evaluate import EvalConfig
    from engine.policy.sources import build_source_stores
    from engine.policy.train import EpisodeSelection, train_policy
    from engine.store.store import DatasetStore

    root = Path(a.root).resolve()
    tasks = [t for t in a.tasks.split(",") if t]
    sources = [s for s in a.sources.split(",") if s]
    demos = sorted(set(a.demos))
    if demos[0] < 1:
        raise SystemExit(f"--demos {a.demos}: counts must be >= 1")
    n_max = demos[-1]
    curve_sources = [s for s in a.curve_sources.split(",") if s] if len(demos) > 1 else []
    curve_tasks = ([t for t in a.curve_tasks.split(",") if t] if a.curve_tasks
                   else tasks[:2]) if len(demos) > 1 else []
    if set(curve_tasks) - set(tasks):
        raise SystemExit(f"--curve-tasks {a.curve_tasks}: not among --tasks {a.tasks}")
    all_sources = list(dict.fromkeys([*sources, *curve_sources]))
    seeds = list(range(a.seed_start, a.seed_start + n_max))
    overrides = [*a.override, *([f"solve.mode={a.mode}"] if a.mode else [])]
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    if a.store:  # converted already: its committed episodes of the tasks
        store = Path(a.store).resolve()
        work = Path(a.work).resolve() if a.work else store
        converted = [{"episode": e.id, "task": e.task, "sr": e.sr, "cached": True}
                     for e in DatasetStore(store, read_only=True).episodes() if e.task in tasks]
        if not converted:
            raise SystemExit(f"--store {store}: no committed episode of {', '.join(tasks)}")
        seeds = []
    else:
        if a.eval_seed_start < a.seed_start + n_max and \
                a.eval_seed_start + a.trials > a.seed_start:
            raise SystemExit(f"--eval-seed-start {a.eval_seed_start}: the evaluation seeds "
                             f"overlap the training seeds {seeds[0]}-{seeds[-1]}")
        t = time.perf_counter()
        episodes = [make_episode(root, tk, s, a.setting, a.width, a.height, a.seconds)
                    for tk in tasks for s in seeds]
        timings["synthesize_s"] = round(time.perf_counter() - t, 1)
        _log(f"{len(episodes)} episodes in {root / 'episodes'}")
        store = work = root / "work"
        t = time.perf_counter()
        converted = convert_all(episodes, work, a.setting, a.config, overrides, a.jobs)
        timings["convert_s"] = round(time.perf_counter() - t, 1)
    converted.sort(key=lambda r: _seed_order(r["episode"]))
    ids = [r["episode"] for r in converted]
    t = time.perf_counter()
    built = build_source_stores(store, root / "sources", all_sources, work=work,
                                episode_ids=ids)
    timings["sources_s"] = round(time.perf_counter() - t, 1)
    _log("source stores: " + ", ".join(f"{s} ({len(b['written'])} written, "
                                        f"{len(b['skipped'])} kept)" for s, b in built.items()))
    config = policy_config(a.policy_config, a.policy, a.tiny)
    evaluate, why = load_evaluator()
    if evaluate is None:
        _log(why)
    by_task = {tk: [r for r in converted if r["task"] == tk] for tk in tasks}
    # the evaluation world: the training episodes' synth config (camera, sizes, room) and
    # length (a shorter --seconds episode is cut at its frame count; the world itself is
    # the task's default length)
    fallback = setting_config(a.setting, a.width, a.height).synth
    synth = {tk: episode_synth(store, v[0]["episode"], fallback)
             for tk, v in by_task.items() if v}
    frames = {tk: DatasetStore(store, read_only=True).open_episode(v[0]["episode"]).frames
              for tk, v in by_task.items() if v}
    # (source, task, demos): the table at the largest count, the curve at each; a count
    # above the task's episodes (an already converted --store) is all of them
    def eff(tk: str, n: int) -> int:
        return min(n, len(by_task[tk]))

    points = [(s, tk, eff(tk, n_max)) for s in sources for tk in tasks]
    table_points = set(points)
    points += sorted({(s, tk, eff(tk, n)) for s in curve_sources for tk in curve_tasks
                      for n in demos} - table_points,
                     key=lambda x: (curve_sources.index(x[0]), curve_tasks.index(x[1]), x[2]))
    results: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    train_s = eval_s = 0.0
    for source, task, n in points:
        chosen = [r["episode"] for r in by_task[task][:n]]
        selection = EpisodeSelection(task=task, success_only=a.success_only, episodes=chosen)
        model = root / "models" / source / f"{task}-{n}demos"
        t = time.perf_counter()
        summary = train_policy(built[source]["store"], model, config, selection,
                               steps=a.steps, batch_size=a.batch_size,
                               checkpoint_every=a.checkpoint_every, device=a.device,
                               num_workers=a.workers)
        train_s += time.perf_counter() - t
        _log(f"trained {source}/{task} on {len(summary['episodes'])} episodes: "
             f"{summary['steps']} steps, loss {summary['final_loss']:.4f}"
             f"{' (cached)' if summary.get('cached') else ''}")
        row: dict[str, Any] = {"source": source, "task": task, "demos": len(chosen),
                               "table": (source, task, n) in table_points,
                               "episodes": summary["episodes"], "successes": None,
                               "trials": None, "sr": None, "ci95": None, "model": str(model)}
        run_row: dict[str, Any] = {**row, "train": summary, "evaluation": None}
        if evaluate is not None:
            out = Path(f"{model}-eval-{task}")
            t = time.perf_counter()
            result = _evaluated(out, model, task, a.trials, a.eval_seed_start)
            if result is None:
                result = evaluate(str(model), task, a.trials, a.eval_seed_start, out,
                                  synth=synth[task],
                                  config=EvalConfig(max_steps=frames[task] - 1),
                                  device=a.device)
            eval_s += time.perf_counter() - t
            row.update(success_rate(result, task))
            run_row.update(row)
            run_row["evaluation"] = {k: result.get(k) for k in (
                "json", "grid", "contact_sheet", "seeds", "seconds", "seconds_per_trial",
                "device")} | {"trials": [{k: tr.get(k) for k in ("seed", "success", "steps",
                                                                 "error")}
                                         for tr in result["trials"]]}
            _log(f"evaluated {source}/{task} ({n} demos): SR {row['sr']:.2f} "
                 f"({row['successes']}/{row['trials']}, Wilson 95 % "
                 f"[{row['ci95'][0]:.2f}, {row['ci95'][1]:.2f}])")
        results.append(row)
        runs.append(run_row)
    timings.update(train_s=round(train_s, 1), evaluate_s=round(eval_s, 1))
    table = [r for r in results if r["table"]]
    sr: dict[str, dict[str, float | None]] = {s: {} for s in sources}
    for r in table:
        sr[r["source"]][r["task"]] = r["sr"]
    ratio = {tk: (round(sr["full"][tk] / sr["expert"][tk], 3)
                  if sr.get("expert", {}).get(tk) else None)
             for tk in tasks if "full" in sr and "expert" in sr}
    curve = None
    if curve_sources:
        curve = {s: {tk: {str(r["demos"]): {k: r[k] for k in ("sr", "successes", "trials",
                                                               "ci95")}
                          for r in sorted(results, key=lambda r: r["demos"])
                          if r["source"] == s and r["task"] == tk}
                     for tk in curve_tasks} for s in curve_sources}
    record = {
        "sr": sr, "trials": a.trials, "demos": demos,
        "demos_per_task": {tk: len(v) for tk, v in by_task.items()},
        "demos_succeeded_per_task": {tk: sum(1 for r in v if r["sr"] == 1.0)
                                     for tk, v in by_task.items()},
        "results": results, "gaps": gaps(results), "full_over_expert": ratio,
        "curve": curve,
        "intervals": "SR: Wilson score 95 % interval; gap between two sources: Newcombe's "
                     "hybrid score interval (1998, method 10) from the two Wilson intervals",
        "success_only": a.success_only,
        "train_seeds": {tk: seeds for tk in tasks} if seeds else None,
        "train_episodes": {tk: [r["episode"] for r in v] for tk, v in by_task.items()},
        "converted_store": str(store), "eval_seed_start": a.eval_seed_start,
        "eval_seeds": list(range(a.eval_seed_start, a.eval_seed_start + a.trials)),
        "eval_max_steps": {tk: n - 1 for tk, n in frames.items()},
        "eval_synth": {tk: c.model_dump(mode="json") for tk, c in synth.items()},
        "setting": a.setting, "steps": a.steps, "policy": config.model_dump(mode="json"),
        "convert_overrides": overrides, "convert_config": a.config,
        "sources": built, "converted": converted, "runs": runs, "evaluation": why,
        "meta": {"host": platform.node(), "python": platform.python_version(),
                 "cpu_count": os.cpu_count(), "argv": sys.argv[1:],
                 "torch_threads": _torch_threads(),
                 "started": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                          time.gmtime(time.time() - (time.perf_counter() - t0))),
                 "wall_s": round(time.perf_counter() - t0, 1), "timings": timings},
    }
    if a.plots and evaluate is not None:
        prefix = Path(a.plots)
        what = (f"{a.setting} setting, {a.steps} steps, {a.trials} trials")
        plot_sr(table, prefix.with_name(prefix.name + "_sr.png"),
                f"downstream SR, {max(r['demos'] for r in table)} demos per task ({what})")
        record["plots"] = [str(prefix.with_name(prefix.name + "_sr.png"))]
        if curve_sources:
            plot_curve([r for r in results if r["source"] in curve_sources
                        and r["task"] in curve_tasks],
                       prefix.with_name(prefix.name + "_curve.png"),
                       f"sample efficiency ({what})")
            record["plots"].append(str(prefix.with_name(prefix.name + "_curve.png")))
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
    ap.add_argument("--demos", type=int, nargs="+", default=[20], help="training episodes "
                    "per task; several counts (e.g. 5 10 20): the sample-efficiency curve "
                    "of --curve-sources on --curve-tasks, the table at the largest")
    ap.add_argument("--seed-start", type=int, default=0, help="first training seed")
    ap.add_argument("--sources", default=",".join(DEFAULT_SOURCES))
    ap.add_argument("--curve-sources", default="full,expert", help="with several --demos")
    ap.add_argument("--curve-tasks", default=None, help="with several --demos (default: "
                    "the first two --tasks)")
    ap.add_argument("--plots", default=None, metavar="PREFIX", help="write PREFIX_sr.png "
                    "(and PREFIX_curve.png), e.g. docs/images/downstream")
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
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads "
                    "(default: torch's; 1 on a shared, loaded CPU, where OpenMP threads "
                    "spin against each other)")
    ap.add_argument("--trials", type=int, default=20, help="evaluation trials per task")
    ap.add_argument("--eval-seed-start", type=int, default=2000)
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)
    if a.threads:
        import torch

        torch.set_num_threads(a.threads)
    record, code = run(a)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=2, default=str) + "\n")
    print(json.dumps({"sr": record["sr"], "trials": record["trials"],
                      "demos_per_task": record["demos_per_task"],
                      "evaluation": record["evaluation"]}, indent=2))
    if code == 0:
        print(markdown_table(record))
    if code == EXIT_NO_EVALUATION:
        _log(f"stopped after training (exit {code}): {record['evaluation']}; wrote {out}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
