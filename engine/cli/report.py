"""``egoengine report STORE``: the HTML report of a dataset store (engine.report)."""

from __future__ import annotations

import argparse
import sys

from engine.cli import EXIT_FAILED, EXIT_OK, SubParsers


def register(sub: SubParsers) -> None:
    """Add ``report`` to the subparsers ``sub``."""
    p = sub.add_parser("report", help="an HTML report of a dataset store (side-by-side "
                       "frames, metrics, links to the videos)")
    p.add_argument("store", metavar="STORE", help="dataset store folder or fsspec URL")
    p.add_argument("--out", metavar="FILE", help="report path (default: STORE/report.html; "
                   "required for a URL)")
    p.add_argument("--work", metavar="DIR", help="the convert run's --work folder, where the "
                   "videos are (default: STORE)")
    p.set_defaults(func=cmd_report, config=None, overrides=[])


def cmd_report(args: argparse.Namespace) -> int:
    """``egoengine report STORE``: write the HTML report, print its path."""
    from engine.report import write_report
    from engine.store.store import StoreError
    try:
        path = write_report(args.store, args.out, args.work)
    except StoreError as e:
        print(f"egoengine report: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    print(f"report: {path}")
    return EXIT_OK
