"""``egoengine convert``: the convert flow as a command of the ``egoengine`` CLI.

The package registers :func:`register` as the entry point ``convert`` of the group
``egoengine.commands`` (pyproject.toml), where ``engine.cli`` finds it: the engine never
imports ``flows``. Importing this module imports neither Prefect nor the flow (every
``egoengine`` call imports it to build the parser); :func:`cmd_convert` does.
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
from typing import Any

from engine.cli import (EXIT_FAILED, EXIT_OK, SubParsers, UsageError, check_output_folder,
                        print_table)
from engine.config import load_config

__all__ = ["cmd_convert", "register", "split_paths_and_overrides"]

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

    try:
        # Prefect's ephemeral server gets 20 s to start by default: too little on a busy
        # 2-core worker; a user's explicit setting wins.
        os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "90")
        from flows.convert import CHAIN, ConvertParams, convert, with_dask  # Prefect loads here
        from flows.progress import StageBar, TaskRunWatcher, state_counts
    except ImportError as e:
        print(f"egoengine convert: error: the convert flow is not available: {e}",
              file=sys.stderr)
        return EXIT_FAILED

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
