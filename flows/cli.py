"""``egoengine convert``, ``egoengine train`` and ``egoengine evaluate``: the flows as
commands of the CLI.

The package registers :func:`register` (convert), :func:`register_train` (train) and
:func:`register_evaluate` (evaluate) as the entry points ``convert`` / ``train`` /
``evaluate`` of the group ``egoengine.commands`` (pyproject.toml), where ``engine.cli``
finds them: the engine never imports ``flows``. Importing this module imports neither
Prefect nor the flows (every ``egoengine`` call imports it to build the parser);
:func:`cmd_convert` / :func:`cmd_train` / :func:`cmd_evaluate` do.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from engine.cli import (EXIT_FAILED, EXIT_OK, Progress, SubParsers, UsageError,
                        check_output_folder, print_table)
from engine.config import load_config

__all__ = ["TrainBar", "cmd_convert", "cmd_evaluate", "cmd_train", "register",
           "register_evaluate", "register_train", "split_paths_and_overrides"]

_OVERRIDE_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*=")


def register(sub: SubParsers) -> None:
    """Add ``convert`` to the subparsers ``sub`` of ``egoengine``."""
    p = sub.add_parser(
        "convert", help="convert episode folders into robot demonstrations (Prefect flow)",
        usage="egoengine convert PATH [PATH ...] --store STORE [--work DIR] [--config FILE] "
              "[--retries N] [--dask N] [--json] [key=value ...]",
        description="Run the convert flow on episode folders. Every stage is cached in "
        "the work folder (STORE itself by default): a re-run recomputes nothing that "
        "finished; a bad folder fails alone. "
        "Runs in Prefect's ephemeral mode unless PREFECT_API_URL names a server.")
    p.add_argument("items", nargs="+", metavar="PATH",
                   help="episode folders (items of the form key=value are config overrides)")
    p.add_argument("--store", required=True, metavar="STORE",
                   help="dataset store: a folder (created when missing or empty) or an "
                   "fsspec URL such as s3://bucket/prefix (pip install '.[s3]')")
    p.add_argument("--work", metavar="DIR",
                   help="folder for the stage artifacts and Prefect's result records "
                   "(default: inside STORE; required when STORE is a URL)")
    p.add_argument("--config", metavar="FILE", help="YAML preset (default: built-in defaults)")
    p.add_argument("--retries", type=int, default=1, metavar="N",
                   help="retries per stage after a transient error (default 1)")
    p.add_argument("--json", action="store_true", help="print the result table as JSON")
    p.add_argument("--dask", type=int, default=0, metavar="N",
                   help="fan the stages out over a local Dask cluster of N processes "
                   "(default: threads in this process)")
    p.set_defaults(func=cmd_convert, overrides=[])


def split_paths_and_overrides(items: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(paths, overrides)``: an item is an override when it reads ``dotted.key=value``
    and is not an existing path."""
    paths: list[str] = []
    overrides: list[str] = []
    for item in items:
        is_override = _OVERRIDE_RE.match(item) is not None and not os.path.exists(item)
        (overrides if is_override else paths).append(item)
    return paths, overrides


def _flow_module(name: str) -> Any:
    """``flows.<name>`` (Prefect loads here), or None after one error line on stderr when it
    cannot be imported. ``name`` is one of this module's constants, never user input.
    Prefect's ephemeral server gets 20 s to start by default: too little on a busy 2-core
    worker, so it gets 90 (a user's explicit setting wins)."""
    import importlib

    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "90")
    try:
        return importlib.import_module(f"flows.{name}")
    except ImportError as e:
        print(f"egoengine {name}: error: the {name} flow is not available: {e}",
              file=sys.stderr)
        return None


def cmd_convert(args: argparse.Namespace) -> int:
    """``egoengine convert PATH... --store STORE``: checks, then the flow (with the stage
    bar on stderr), then the table."""
    if args.retries < 0:
        raise UsageError(f"--retries must be >= 0, got {args.retries}")
    if args.dask < 0:
        raise UsageError(f"--dask must be >= 0, got {args.dask}")
    paths, overrides = split_paths_and_overrides([*args.items, *args.overrides])
    if not paths:
        raise UsageError("no episode folder given")
    load_config(args.config, overrides)  # ConfigError -> exit 2 before anything runs
    for path in paths:
        if not Path(path).is_dir():
            what = "does not exist" if not Path(path).exists() else "is not a folder"
            raise UsageError(f"episode folder {path} {what}")
    from engine.store.store import DatasetStore, StoreError, is_url

    remote = is_url(args.store)
    store = args.store if remote else str(Path(args.store))
    if remote:
        if not args.work:
            raise UsageError(f"--store {store} is a URL: give --work DIR, a local or shared "
                             "folder for the stage artifacts")
    else:
        check_output_folder(Path(store), "--store")
    if args.work:
        check_output_folder(Path(args.work), "--work")
    try:
        DatasetStore(store, create=True)
    except StoreError as e:
        raise UsageError(f"--store: {e}") from None

    mod = _flow_module("convert")
    if mod is None:
        return EXIT_FAILED
    CHAIN, ConvertParams, convert, with_dask = (mod.CHAIN, mod.ConvertParams, mod.convert,
                                                mod.with_dask)
    from flows.progress import StageBar, TaskRunWatcher, state_counts

    params = ConvertParams(videos=paths, store=store, work=args.work, config=args.config,
                           overrides=overrides, retries=args.retries)
    flow_fn = with_dask(args.dask) if args.dask else convert
    bar = StageBar([t.name for t in CHAIN], episodes=len(paths))
    watcher = TaskRunWatcher(bar.update)
    flow_fn = flow_fn.with_options(on_running=[*flow_fn.on_running_hooks, watcher.hook()])
    rows: Any = None
    try:
        state = flow_fn(params, return_state=True)
        rows = state.result(raise_on_failure=False)
    finally:
        if isinstance(rows, list):  # until the API has recorded every stage's final state
            table = Counter((stage, name) for r in rows for stage, name in r["stages"].items())
            watcher.stop(until=lambda runs: state_counts(runs) == table)
        else:
            watcher.stop()
        bar.close()
    if watcher.error is not None:
        print(f"egoengine convert: warning: the stage bar could not read the task runs: "
              f"{watcher.error}", file=sys.stderr)
    if not isinstance(rows, list):
        print(f"egoengine convert: error: the flow failed: {state.message or rows}",
              file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print_table(("episode", "status", "stages", "error"),
                    [(r["episode"], r["status"],
                      ", ".join(f"{k}={v}" for k, v in r["stages"].items()),
                      r["error"] or "") for r in rows])
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        print(f"egoengine convert: {r['path']}: {r['error']}", file=sys.stderr)
    return EXIT_FAILED if failed else EXIT_OK


# ------------------------------------------------------------------ egoengine train
def register_train(sub: SubParsers) -> None:
    """Add ``train`` to the subparsers ``sub`` of ``egoengine``."""
    p = sub.add_parser(
        "train", help="train a policy on episodes of a dataset store (Prefect flow)",
        usage="egoengine train --store STORE --out MODEL [--task T] [--source S] "
              "[--success-only] [--episodes ID,...] [--steps N] [--batch-size B] "
              "[--checkpoint-every N] [--device auto|cpu|cuda] [--workers N] "
              "[--config FILE] [--set key=value ...] [--work DIR] [--retries N] [--json]",
        description="Run the train flow: select episodes, train the flow-matching policy "
        "with periodic checkpoints (a killed run resumes from the last one), write the "
        "model folder to MODEL. Cached by (the selected episodes' committed data, the "
        "policy config, the training code version): a re-run returns at once. "
        "Runs in Prefect's ephemeral mode unless PREFECT_API_URL names a server.")
    p.add_argument("--store", required=True, metavar="STORE",
                   help="dataset store: a folder or an fsspec URL")
    p.add_argument("--out", required=True, metavar="MODEL",
                   help="model folder to write (new, empty, or an earlier model folder)")
    p.add_argument("--task", help="only episodes of this task (e.g. mustard)")
    p.add_argument("--source", help="only episodes of this source (e.g. synthetic)")
    p.add_argument("--success-only", action="store_true",
                   help="only successful episodes (sr = 1)")
    p.add_argument("--episodes", metavar="ID,...", help="only these episode ids, "
                   "comma-separated")
    p.add_argument("--steps", type=int, default=1000, metavar="N",
                   help="optimisation steps (default 1000)")
    p.add_argument("--batch-size", type=int, metavar="B",
                   help="samples per step (default: the policy config's, 16)")
    p.add_argument("--checkpoint-every", type=int, default=100, metavar="N",
                   help="steps between checkpoints (default 100)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto (default): CUDA when available, else the CPU")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="DataLoader worker processes (default 2; 0: in this process)")
    p.add_argument("--config", metavar="FILE",
                   help="YAML of policy config fields (default: built-in)")
    p.add_argument("--set", action="append", default=[], metavar="key=value", dest="set",
                   help="a policy config override, e.g. --set hidden_dim=64 (repeatable)")
    p.add_argument("--work", metavar="DIR", help="folder for checkpoints, the model "
                   "artifact and Prefect's result records (default: inside STORE; "
                   "required when STORE is a URL)")
    p.add_argument("--retries", type=int, default=1, metavar="N",
                   help="retries after a transient error (default 1)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_train)


def _hms(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class TrainBar(Progress):
    """Training progress on a stream (stderr): a ``\\r``-updated line on a terminal,
    otherwise one line at every 10 % of the steps; each shows steps, loss, speed and ETA.
    (The stream, terminal test and :meth:`close` are :class:`engine.cli.Progress`'s.)"""

    def __init__(self, stream: TextIO | None = None) -> None:
        super().__init__(stream)
        self.tenth = -1

    @staticmethod
    def line(p: Any) -> str:
        """``[train] 40/100 steps  loss 0.1234  2.10 steps/s  ETA 0:00:28`` of a
        :class:`~engine.policy.train.TrainProgress`."""
        loss = "   -  " if p.loss is None else f"{p.loss:.4f}"
        rate = (p.step - p.start) / p.elapsed_s if p.elapsed_s > 0 else None
        speed = f"{rate:.2f} steps/s" if rate else "- steps/s"
        resumed = f" (resumed at {p.start})" if p.start else ""
        return (f"[train] {p.step}/{p.steps} steps{resumed}  loss {loss}  {speed}  "
                f"ETA {_hms(p.eta_s)}")

    def __call__(self, p: Any) -> None:
        if self.tty:
            self.stream.write("\r" + self.line(p))
            self.open_line = True
            if p.step >= p.steps:
                self.close()
        else:
            tenth = min(10, (10 * p.step) // max(1, p.steps))
            if tenth > self.tenth:
                self.tenth = tenth
                self.stream.write(self.line(p) + "\n")
        self.stream.flush()


def cmd_train(args: argparse.Namespace) -> int:
    """``egoengine train --store S --out M``: checks (config, store, selection), then the
    flow with the progress bar on stderr, then the summary."""
    for flag, value, least in (("--steps", args.steps, 1), ("--checkpoint-every",
                               args.checkpoint_every, 1), ("--workers", args.workers, 0),
                               ("--retries", args.retries, 0),
                               ("--batch-size", args.batch_size, 1)):
        if value is not None and value < least:
            raise UsageError(f"{flag} must be >= {least}, got {value}")
    from engine.errors import EgoEngineError
    from engine.policy.train import (DeviceError, EmptySelectionError, EpisodeSelection,
                                     check_model_out, load_policy_config, plan_training,
                                     resolve_device)
    from engine.store.store import DatasetStore, StoreError, is_url

    overrides = list(args.set)
    if args.batch_size is not None:
        overrides.append(f"batch_size={args.batch_size}")
    config = load_policy_config(args.config, overrides)  # ConfigError -> exit 2
    remote = is_url(args.store)
    if remote and not args.work:
        raise UsageError(f"--store {args.store} is a URL: give --work DIR, a local or "
                         "shared folder for the checkpoints and the model")
    try:
        store = DatasetStore(args.store if remote else Path(args.store), read_only=True)
    except StoreError as e:
        raise UsageError(f"--store: {e}") from None
    check_output_folder(Path(args.out), "--out")
    try:
        check_model_out(args.out)
    except EgoEngineError as e:
        raise UsageError(f"--out {e}") from None
    if args.work:
        check_output_folder(Path(args.work), "--work")
    episodes = [e.strip() for e in args.episodes.split(",") if e.strip()] \
        if args.episodes else []
    selection = EpisodeSelection(task=args.task, source=args.source,
                                 success_only=args.success_only, episodes=episodes or None)
    try:
        plan_training(store, config, selection, args.steps)
    except (EmptySelectionError, FileNotFoundError) as e:
        raise UsageError(str(e)) from None
    try:
        resolve_device(args.device)
    except DeviceError as e:
        raise UsageError(str(e)) from None

    mod = _flow_module("train")
    if mod is None:
        return EXIT_FAILED
    TrainParams, listening, train = mod.TrainParams, mod.listening, mod.train
    params = TrainParams(store=args.store, out=args.out, work=args.work, task=args.task,
                         source=args.source, success_only=args.success_only,
                         episodes=episodes, steps=args.steps, batch_size=args.batch_size,
                         checkpoint_every=args.checkpoint_every, config=args.config,
                         overrides=list(args.set), device=args.device,
                         num_workers=args.workers, retries=args.retries)
    bar = TrainBar()
    try:
        with listening(bar):
            state = train(params, return_state=True)
        summary = state.result(raise_on_failure=False)
    finally:
        bar.close()
    if not isinstance(summary, dict):
        print(f"egoengine train: error: the flow failed: {state.message or summary}",
              file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print_table(("model", "status", "steps", "final loss", "device", "seconds"),
                    [(str(summary["out"]), summary["status"], str(summary["steps"]),
                      f"{summary['final_loss']:.4f}", summary["device"],
                      f"{summary['seconds']:.1f}")])
    return EXIT_OK


# ------------------------------------------------------------------ egoengine evaluate
def register_evaluate(sub: SubParsers) -> None:
    """Add ``evaluate`` to the subparsers ``sub`` of ``egoengine``."""
    p = sub.add_parser(
        "evaluate", help="evaluate a policy closed loop in the synthetic world (Prefect flow)",
        usage="egoengine evaluate --model MODEL --task T [--trials N] [--seed-start S] "
              "[--out DIR] [--n-action-steps N] [--max-steps N] [--device auto|cpu|cuda] "
              "[--config FILE] [--set key=value ...] [--json]",
        description="Run the evaluate flow: per trial a fresh synthetic world of (task, "
        "seed) with the robot hand in the human's place, the policy driving it closed loop "
        "from the egocentric camera, the task's own success rule. Writes eval.json (per-"
        "trial success, SR with a Wilson 95%% interval), grid.mp4 and contact_sheet.png "
        "into --out. Runs in Prefect's ephemeral mode unless PREFECT_API_URL names a "
        "server.")
    p.add_argument("--model", required=True, metavar="MODEL",
                   help="model folder written by egoengine train")
    p.add_argument("--task", required=True, choices=("mustard", "drawer", "hammer", "flower"))
    p.add_argument("--trials", type=int, default=10, metavar="N",
                   help="trials, one seed each (default 10)")
    p.add_argument("--seed-start", type=int, default=2000, metavar="S",
                   help="first seed (default 2000: disjoint from the training seeds)")
    p.add_argument("--out", metavar="DIR", help="output folder (default MODEL-eval-TASK)")
    p.add_argument("--n-action-steps", type=int, metavar="N",
                   help="actions executed per sampled chunk (default: the chunk length)")
    p.add_argument("--max-steps", type=int, metavar="N",
                   help="control steps per trial (default: the human episode's length)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto (default): CUDA for the policy when available")
    p.add_argument("--config", metavar="FILE",
                   help="YAML preset whose synth section sizes the world")
    p.add_argument("--set", action="append", default=[], metavar="key=value", dest="set",
                   help="a dotted preset override, e.g. --set synth.width=320 (repeatable)")
    p.add_argument("--json", action="store_true", help="print the eval.json record")
    p.set_defaults(func=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``egoengine evaluate --model M --task T``: checks (model, config, out), then the flow
    with one progress line per trial on stderr, then the SR table."""
    for flag, value, least in (("--trials", args.trials, 1), ("--seed-start",
                               args.seed_start, 0), ("--n-action-steps",
                               args.n_action_steps, 1), ("--max-steps", args.max_steps, 1)):
        if value is not None and value < least:
            raise UsageError(f"{flag} must be >= {least}, got {value}")
    from engine.policy.evaluate import EvalError, load_for_eval
    from engine.policy.train import DeviceError

    load_config(args.config, list(args.set))  # ConfigError -> exit 2
    try:
        load_for_eval(args.model, args.device)
    except (EvalError, DeviceError) as e:
        raise UsageError(f"--model {e}") from None
    if args.out:
        check_output_folder(Path(args.out), "--out")
    mod = _flow_module("evaluate")
    if mod is None:
        return EXIT_FAILED
    EvaluateParams, evaluate, listening = mod.EvaluateParams, mod.evaluate, mod.listening
    params = EvaluateParams(model=args.model, task=args.task, trials=args.trials,
                            seed_start=args.seed_start, out=args.out,
                            n_action_steps=args.n_action_steps, max_steps=args.max_steps,
                            config=args.config, overrides=list(args.set), device=args.device)

    def line(done: int, total: int, message: str) -> None:
        print(f"[evaluate] {message}", file=sys.stderr, flush=True)

    with listening(line):
        state = evaluate(params, return_state=True)
    record = state.result(raise_on_failure=False)
    if not isinstance(record, dict):
        print(f"egoengine evaluate: error: the flow failed: {state.message or record}",
              file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(record, indent=2))
    else:
        s = record["sr"][args.task]
        lo, hi = s["ci95"]
        print_table(("task", "SR", "trials", "95% CI", "seeds", "out"),
                    [(args.task, f"{s['sr']:.2f}", f"{s['successes']}/{s['trials']}",
                      f"[{lo:.2f}, {hi:.2f}]",
                      f"{record['seeds'][0]}..{record['seeds'][-1]}",
                      str(Path(record["json"]).parent))])
    return EXIT_OK
