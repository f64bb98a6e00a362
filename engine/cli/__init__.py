"""The ``egoengine`` command line: the parser, ``main()`` and the helpers its commands share.

One module per command group, each with ``register(sub)`` adding its subcommands:
``episode`` (synth, validate), ``stages`` (twin, retarget, solve, render), ``report``,
``config`` (config show), ``store`` (store info, store gc), ``export`` (export lerobot,
export diffusion-policy), ``view`` (a Rerun recording). Command groups that live outside
the engine plug in the same way through the entry-point group ``egoengine.commands``: the
package registers ``convert = "flows.cli:register"``, ``train =
"flows.cli:register_train"`` and ``evaluate = "flows.cli:register_evaluate"`` (the Prefect
flows), so ``engine`` never imports ``flows`` or Prefect.

Exit codes: 0 success, 1 the work itself failed (invalid episode, synthesis error, an episode
that did not convert), 2 bad usage (arguments, config). Every user error is one line on stderr.
Heavy modules (the synthetic world, the episode format, Prefect and the flows) are imported
inside the commands, so ``egoengine --help`` and argument errors stay fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn, TextIO

from engine.config import ConfigError, load_config
from engine.errors import EgoEngineError

__all__ = ["ENTRY_POINT_GROUP", "EXIT_FAILED", "EXIT_OK", "EXIT_USAGE", "KNOWN_PLUGINS",
           "Progress", "SubParsers", "UsageError", "add_config_args", "build_parser",
           "check_output_folder", "main", "print_table"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

#: Entry-point group of the command groups that live outside ``engine``: each entry point is
#: ``<command> = "<module>:<function>"``, the function takes the subparsers action.
ENTRY_POINT_GROUP = "egoengine.commands"

#: The plug-ins this repository ships, as its pyproject.toml registers them. Used only for a
#: name the installed metadata lacks: an editable install made before the entry point was
#: added (its metadata is only rewritten by a reinstall) still gets ``convert`` / ``train`` /
#: ``evaluate``.
#: A fixed allowlist, imported through importlib only when importable, so ``engine`` keeps
#: no static import of ``flows``; nothing here ever comes from user input.
KNOWN_PLUGINS: tuple[tuple[str, str], ...] = (("convert", "flows.cli:register"),
                                              ("train", "flows.cli:register_train"),
                                              ("evaluate", "flows.cli:register_evaluate"))

#: What a command group's ``register(sub)`` gets: ``ArgumentParser.add_subparsers()``'s
#: action (its class, ``argparse._SubParsersAction``, is private).
SubParsers = Any


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class UsageError(EgoEngineError):
    """A bad argument, reported as one line with exit code 2."""


def _version() -> str:
    try:
        return metadata.version("egoengine")
    except metadata.PackageNotFoundError:
        return "unknown"


def add_config_args(p: argparse.ArgumentParser, *, checked: bool = False) -> None:
    """``--config FILE`` and trailing ``key=value`` overrides. ``checked``: the command reads
    no setting itself, :func:`main` loads the config first so that a bad file or override
    fails the same way as everywhere."""
    p.add_argument("--config", metavar="FILE", help="YAML preset (default: built-in defaults)")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="dotted overrides applied after the file, e.g. synth.width=320")
    if checked:
        p.set_defaults(check_config=True)


def _plugins() -> list[tuple[str, str, Callable[[SubParsers], None] | None, str]]:
    """``(command, "module:function", register or None, why not)`` of every plug-in command
    group: the installed entry points of :data:`ENTRY_POINT_GROUP`, then the
    :data:`KNOWN_PLUGINS` the metadata lacks. One that cannot be imported comes with
    ``None`` and the import error."""
    found: list[tuple[str, str, Callable[[SubParsers], None] | None, str]] = []
    names: set[str] = set()
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in names:
            continue
        names.add(ep.name)
        try:
            found.append((ep.name, ep.value, ep.load(), ""))
        except (ImportError, AttributeError) as e:
            found.append((ep.name, ep.value, None, str(e)))
    for name, value in KNOWN_PLUGINS:
        if name in names:
            continue
        module, _, attr = value.partition(":")
        try:
            found.append((name, value, getattr(importlib.import_module(module), attr), ""))
        except (ImportError, AttributeError) as e:
            found.append((name, value, None, str(e)))
    return found


def _unavailable(sub: SubParsers, name: str, value: str, why: str) -> None:
    """A stand-in for plug-in command ``name`` whose module cannot be imported: any
    arguments, one clear error, exit 1."""

    hint = ("; it comes with the egoengine package's flows and Prefect: install the whole "
            "package (pip install -e .)") if (name, value) in KNOWN_PLUGINS else ""

    def run(args: argparse.Namespace) -> int:
        print(f"egoengine {name}: error: the {name} command is not available: cannot "
              f"import {value} ({why}){hint}", file=sys.stderr)
        return EXIT_FAILED

    p = sub.add_parser(name, help=f"(not available: {why})", add_help=False)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=run, overrides=[])


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``egoengine``: the engine's command groups, then the plug-ins."""
    from engine.cli import config, episode, export, report, stages, store, view

    parser = _Parser(prog="egoengine", description="EgoEngine: egocentric human videos -> "
                     "robot demonstrations.")
    parser.add_argument("--version", action="version", version=f"egoengine {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for group in (episode, stages, report, config, store, export, view):
        group.register(sub)
    for name, value, register, why in _plugins():
        if register is None:
            _unavailable(sub, name, value, why)
        else:
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``egoengine`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
    except SystemExit as e:  # --help, --version, argument errors
        return int(e.code) if isinstance(e.code, int) else EXIT_USAGE
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    prog = f"egoengine {args.command}"
    # key=value items after an option (``--out d a=1 --seed 0 b=2``) arrive as extras.
    flags = [x for x in extra if x.startswith("-")]
    if flags:
        print(f"{prog}: error: unrecognized arguments: {' '.join(flags)}", file=sys.stderr)
        return EXIT_USAGE
    if extra:
        if not hasattr(args, "overrides"):
            print(f"{prog}: error: unexpected arguments: {' '.join(extra)}", file=sys.stderr)
            return EXIT_USAGE
        args.overrides = [*args.overrides, *extra]
    try:
        if getattr(args, "check_config", False):
            load_config(args.config, args.overrides)
        return int(args.func(args))
    except UsageError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ConfigError as e:
        for line in e.problems:
            print(f"{prog}: config error: {line}", file=sys.stderr)
        return EXIT_USAGE


# ------------------------------------------------------------------ shared helpers
def check_output_folder(out: Path, flag: str = "--out") -> None:
    """Raise :class:`UsageError` unless ``out`` (given as option ``flag``) can be written:
    creates its parent folder and a temporary file there (removed again). ``out`` itself is
    not created."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"{flag} {out} exists and is not a folder")
    parent = out.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"cannot create the parent folder of {flag} {out}: "
                         f"{e.strerror or e}") from None
    for folder in [parent, *([out] if out.is_dir() else [])]:
        try:
            fd, tmp = tempfile.mkstemp(prefix=".egoengine-write-test-", dir=folder)
        except OSError as e:
            raise UsageError(f"output folder {folder} is not writable: "
                             f"{e.strerror or e}") from None
        os.close(fd)
        os.unlink(tmp)


class Progress:
    """``progress(done, total, stage)`` callback: a ``\\r``-updated line on a terminal,
    otherwise one line per stage at every 25 %."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.stage: str | None = None
        self.quarter = -1  # last quarter printed for the current stage (non-TTY)
        self.open_line = False  # a \r line is waiting for its newline (TTY)

    def __call__(self, done: int, total: int, stage: str) -> None:
        if stage != self.stage:
            self.close()
            self.stage, self.quarter = stage, -1
        if self.tty:
            self.stream.write(f"\r[{stage}] {done}/{total}")
            self.open_line = True
            if total > 0 and done >= total:
                self.close()
        else:
            quarter = 4 if total <= 0 else min(4, (4 * done) // total)
            if quarter > self.quarter:
                self.quarter = quarter
                self.stream.write(f"[{stage}] {done}/{total}\n")
        self.stream.flush()

    def close(self) -> None:
        """End a pending terminal line."""
        if self.open_line:
            self.stream.write("\n")
            self.stream.flush()
            self.open_line = False


def print_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    """Left-aligned columns separated by two spaces, on stdout."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for row in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
