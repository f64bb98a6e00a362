"""``egoengine store info | gc``: inspect or clean a dataset store (engine.store)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from engine.cli import (EXIT_FAILED, EXIT_OK, SubParsers, UsageError, add_config_args,
                        print_table)


def register(sub: SubParsers) -> None:
    """Add ``store info`` and ``store gc`` to the subparsers ``sub``."""
    p = sub.add_parser("store", help="inspect or clean a dataset store")
    store_sub = p.add_subparsers(dest="store_command", metavar="ACTION", required=True)
    p = store_sub.add_parser("info", help="list the committed episodes of a store",
                             description="List the committed episodes of a dataset store.")
    p.add_argument("store", metavar="STORE", help="dataset store folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_config_args(p, checked=True)
    p.set_defaults(func=cmd_store_info)
    p = store_sub.add_parser("gc", help="delete uncommitted and replaced write attempts",
                             description="Delete write attempts that no commit references "
                             "and that are older than the grace period.")
    p.add_argument("store", metavar="STORE", help="dataset store folder")
    p.add_argument("--grace-s", type=float, default=3600.0, metavar="S",
                   help="spare attempts younger than S seconds (in-flight writers; "
                   "default 3600)")
    add_config_args(p, checked=True)
    p.set_defaults(func=cmd_store_gc)


def _open_store(path: str, *, read_only: bool) -> Any:
    """The :class:`DatasetStore` at ``path``, or ``None`` after printing one error line."""
    from engine.store.store import DatasetStore, StoreError

    try:
        return DatasetStore(path, read_only=read_only)
    except StoreError as e:
        print(f"egoengine store: error: {e}", file=sys.stderr)
        return None


def _format_sr(sr: float | None) -> str:
    return "-" if sr is None else f"{sr:.2f}"


def cmd_store_info(args: argparse.Namespace) -> int:
    """``egoengine store info STORE [--json]``: the committed episodes."""
    store = _open_store(args.store, read_only=True)
    if store is None:
        return EXIT_FAILED
    info = store.info()
    if args.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    print(f"{info['root']}: {info['format']} v{info['version']}, "
          f"{info['num_episodes']} episodes, {info['num_frames']} frames")
    if info["episodes"]:
        print_table(("id", "source", "task", "frames", "fps", "sr", "committed_at"),
                    [(e["id"], e["source"], e["task"], str(e["frames"]), f"{e['fps']:g}",
                      _format_sr(e["sr"]), e["committed_at"]) for e in info["episodes"]])
    return EXIT_OK


def cmd_store_gc(args: argparse.Namespace) -> int:
    """``egoengine store gc STORE [--grace-s S]``: delete garbage attempts."""
    if not (math.isfinite(args.grace_s) and args.grace_s >= 0):
        raise UsageError(f"--grace-s must be a number of seconds >= 0, got {args.grace_s}")
    store = _open_store(args.store, read_only=False)
    if store is None:
        return EXIT_FAILED
    deleted = store.gc(grace_s=args.grace_s)
    for item in deleted:
        print(f"deleted attempt {item}")
    print(f"{args.store}: deleted {len(deleted)} attempt(s)")
    return EXIT_OK
