"""``egoengine synth`` and ``egoengine validate``: make and check episode folders."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from engine.cli import (EXIT_FAILED, EXIT_OK, EXIT_USAGE, Progress, SubParsers, UsageError,
                        add_config_args, check_output_folder)
from engine.config import load_config

TASKS: tuple[str, ...] = ("mustard", "drawer", "hammer", "flower")


def register(sub: SubParsers) -> None:
    """Add ``synth`` and ``validate`` to the subparsers ``sub``."""
    p = sub.add_parser("synth", help="generate one synthetic egocentric episode",
                       description="Generate one episode of the synthetic egocentric world.")
    p.add_argument("--task", required=True, metavar="{" + ",".join(TASKS) + "}",
                   help="task to perform")
    p.add_argument("--seed", required=True, type=int, metavar="N", help="random seed (>= 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="episode folder to write")
    p.add_argument("--seconds", type=float, metavar="S",
                   help="episode length in seconds (default: the task's own length)")
    add_config_args(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("validate", help="check an episode folder",
                       description="Check an episode folder against the episode format.")
    p.add_argument("path", metavar="PATH", help="episode folder")
    add_config_args(p, checked=True)  # no setting changes validation yet
    p.set_defaults(func=cmd_validate)


def cmd_synth(args: argparse.Namespace) -> int:
    """``egoengine synth``: arguments, then config, then the output folder, then generate."""
    if args.task not in TASKS:
        raise UsageError(f"unknown task {args.task!r} (valid tasks: {', '.join(TASKS)})")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UsageError(f"--seconds must be a positive number of seconds, got {args.seconds}")
    cfg = load_config(args.config, args.overrides)
    out = Path(args.out)
    check_output_folder(out)

    try:
        from engine.synth.generate import SynthError, synthesize
    except ImportError as e:
        print(f"egoengine synth: error: the synthetic world is not available: {e}",
              file=sys.stderr)
        return EXIT_FAILED
    progress = Progress()
    try:
        summary = synthesize(task=args.task, seed=args.seed, out_dir=out, cfg=cfg.synth,
                             seconds=args.seconds, progress=progress)
    except SynthError as e:  # a request the world cannot honour (e.g. too short --seconds)
        progress.close()
        print(f"egoengine synth: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:
        progress.close()
        if os.environ.get("EGOENGINE_DEBUG"):
            raise
        print(f"egoengine synth: error: synthesis failed: {type(e).__name__}: {e} "
              "(set EGOENGINE_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_FAILED
    progress.close()
    print(json.dumps(summary, indent=2, default=str))
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    """``egoengine validate PATH``: one line per problem on stdout; exit 1 if any."""
    from engine.episode import validate_episode

    problems = validate_episode(args.path)
    for problem in problems:
        print(f"{args.path}: {problem}")
    if problems:
        return EXIT_FAILED
    meta: dict[str, Any] = json.loads((Path(args.path) / "episode.json").read_text())
    print(f"{args.path}: valid episode ({meta['num_frames']} frames, task {meta['task']})")
    return EXIT_OK
