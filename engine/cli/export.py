"""``egoengine export lerobot | diffusion-policy``: a dataset store in the formats
robot-learning stacks load (engine.export). Progress on stderr, the summary on stdout."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from engine.cli import EXIT_FAILED, EXIT_OK, Progress, SubParsers


def register(sub: SubParsers) -> None:
    """Add ``export lerobot`` and ``export diffusion-policy`` to the subparsers ``sub``."""
    p = sub.add_parser("export", help="export a dataset store to LeRobot v3 or Diffusion "
                       "Policy")
    export_sub = p.add_subparsers(dest="export_command", metavar="FORMAT", required=True)
    p = export_sub.add_parser(
        "lerobot", help="a LeRobot dataset v3.0 folder (parquet + H.264 MP4 + meta)",
        description="Write committed episodes of a dataset store as a LeRobot dataset v3.0 "
        "folder. The folder appears only when complete.")
    _common(p, "DIR", "output folder (missing or empty, or --overwrite)")
    p.add_argument("--repo-id", metavar="NAME", help="the dataset's name, e.g. user/name "
                   "(default: egoengine/<store folder name>)")
    p.add_argument("--crf", type=int, default=18, metavar="N",
                   help="H.264 quality, 0 (lossless) .. 51 (default 18)")
    p.add_argument("--preset", default="ultrafast", metavar="NAME",
                   help="x264 speed preset, ultrafast (default) .. veryslow: slower "
                   "presets give smaller files")
    p.set_defaults(func=cmd_export)
    p = export_sub.add_parser(
        "diffusion-policy", help="a Diffusion Policy ReplayBuffer (zarr format 2)",
        description="Write committed episodes of a dataset store as a Diffusion Policy "
        "ReplayBuffer zarr (format 2: data/img, data/state, data/action, "
        "meta/episode_ends). The zarr appears only when complete.")
    _common(p, "PATH.zarr", "output zarr folder (missing or empty, or --overwrite)")
    p.set_defaults(func=cmd_export)


def _common(p: argparse.ArgumentParser, metavar: str, help_out: str) -> None:
    p.add_argument("store", metavar="STORE", help="dataset store: a folder or an fsspec URL")
    p.add_argument("--out", required=True, metavar=metavar, help=help_out)
    p.add_argument("--episodes", nargs="+", metavar="ID", help="only these episode ids, in "
                   "this order (default: all, sorted by id)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a non-empty output (only once the new one is complete)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def cmd_export(args: argparse.Namespace) -> int:
    """Run one export; one error line and exit 1 for a bad store, an unknown episode, an
    existing output or episodes that do not fit one dataset."""
    prog = f"egoengine export {args.export_command}"
    try:
        from engine.export import ExportError
        from engine.export.diffusion_policy import export_diffusion_policy
        from engine.export.lerobot import export_lerobot
        from engine.export.video import VideoOptions
    except ImportError as e:
        print(f"{prog}: error: cannot import the exporters ({e}); install the package's "
              "dependencies (pip install -e .)", file=sys.stderr)
        return EXIT_FAILED
    progress = Progress()
    summary: dict[str, Any]
    try:
        if args.export_command == "lerobot":
            try:
                video = VideoOptions(crf=args.crf, preset=args.preset)
            except ValueError as e:
                raise ExportError(f"--{e}") from None
            summary = export_lerobot(args.store, args.out, repo_id=args.repo_id,
                                     episodes=args.episodes, overwrite=args.overwrite,
                                     video=video, progress=progress)
        else:
            summary = export_diffusion_policy(args.store, args.out, episodes=args.episodes,
                                              overwrite=args.overwrite, progress=progress)
    except ExportError as e:
        progress.close()
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    progress.close()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{summary['out']}: {summary['episodes']} episodes, {summary['frames']} frames "
              f"({args.export_command}, {summary['seconds']:.1f} s)")
    return EXIT_OK
