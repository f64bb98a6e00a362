"""``egoengine view EPISODE|STORE --rrd OUT.rrd``: a Rerun recording of one episode
(engine.viz; the ``viz`` extra)."""

from __future__ import annotations

import argparse
import json
import sys

from engine.cli import EXIT_FAILED, EXIT_OK, SubParsers


def register(sub: SubParsers) -> None:
    """Add ``view`` to the subparsers ``sub``."""
    p = sub.add_parser("view", help="save a Rerun recording (.rrd) of an episode: camera, "
                       "frames, hand keypoints, retargeted and solved robot, object poses, "
                       "chunk modes (needs the viz extra)")
    p.add_argument("path", metavar="EPISODE|STORE", help="episode folder or dataset store")
    p.add_argument("--rrd", metavar="OUT.rrd", required=True, help="the recording to write "
                   "(open it with `rerun OUT.rrd`)")
    p.add_argument("--episode", metavar="ID", help="the store episode to record (default: "
                   "the first committed one)")
    p.add_argument("--work", metavar="DIR", help="where the stage artifacts are (default: "
                   "STORE, or EPISODE/../<name>_work as the stage commands use)")
    p.set_defaults(func=cmd_view, config=None, overrides=[])


def cmd_view(args: argparse.Namespace) -> int:
    """Write the recording; print one JSON line (``rrd``, ``episode``, ``sources``)."""
    from engine.errors import EgoEngineError
    from engine.viz import write_recording
    try:
        info = write_recording(args.path, args.rrd, episode_id=args.episode, work=args.work)
    except EgoEngineError as e:
        print(f"egoengine view: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    print(json.dumps(info))
    return EXIT_OK
