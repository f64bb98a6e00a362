"""The ``egoengine`` command line: ``synth``, ``validate``, ``config show``, ``store info|gc``,
``convert``.

Exit codes: 0 success, 1 the work itself failed (invalid episode, synthesis error, an episode
that did not convert), 2 bad usage (arguments, config). Every user error is one line on stderr.
Heavy modules (the synthetic world, the episode format, Prefect and the flows) are imported
inside the commands, so ``engine`` itself never imports Prefect.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NoReturn, TextIO

import yaml

from engine.config import ConfigError, EngineConfig, dump_config, load_config

TASKS: tuple[str, ...] = ("mustard", "drawer", "hammer", "flower")
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class UsageError(Exception):
    """A bad argument, reported as one line with exit code 2."""


def _version() -> str:
    try:
        return metadata.version("egoengine")
    except metadata.PackageNotFoundError:
        return "unknown"


def _add_config_args(p: argparse.ArgumentParser) -> None:
    """``--config FILE`` and trailing ``key=value`` overrides."""
    p.add_argument("--config", metavar="FILE", help="YAML preset (default: built-in defaults)")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="dotted overrides applied after the file, e.g. synth.width=320")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``egoengine``."""
    parser = _Parser(prog="egoengine", description="EgoEngine: egocentric human videos -> "
                     "robot demonstrations.")
    parser.add_argument("--version", action="version", version=f"egoengine {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("synth", help="generate one synthetic egocentric episode",
                       description="Generate one episode of the synthetic egocentric world.")
    p.add_argument("--task", required=True, metavar="{" + ",".join(TASKS) + "}",
                   help="task to perform")
    p.add_argument("--seed", required=True, type=int, metavar="N", help="random seed (>= 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="episode folder to write")
    p.add_argument("--seconds", type=float, metavar="S",
                   help="episode length in seconds (default: the task's own length)")
    _add_config_args(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("validate", help="check an episode folder",
                       description="Check an episode folder against the episode format.")
    p.add_argument("path", metavar="PATH", help="episode folder")
    _add_config_args(p)  # read and checked like everywhere; no setting changes validation yet
    p.set_defaults(func=cmd_validate)

    for name, helptext in (("twin", "build the digital twin of an episode (depth, masks, "
                                     "object poses, alignment)"),
                           ("retarget", "retarget the human hand(s) of an episode to the XHand")):
        p = sub.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:]
                           + ". Writes the stage artifacts documented in docs/formats.md.")
        p.add_argument("episode", metavar="EPISODE", help="episode folder")
        p.add_argument("--out", metavar="DIR",
                       help=f"output folder (default: EPISODE/../<id>_{name})")
        _add_config_args(p)
        p.set_defaults(func=cmd_twin if name == "twin" else cmd_retarget)

    p = sub.add_parser("solve", help="solve an episode in simulation (replay, MPC, RL, adaptive)",
                       description="Turn the retargeted reference into an executable robot "
                       "trajectory in the simulated twin. Reads the twin and retarget "
                       "artifacts; writes solve.npz, solve.json (SR, Step, Reward, Cost) and "
                       "preview.mp4 (docs/solve.md).")
    p.add_argument("episode", metavar="EPISODE", help="episode folder")
    p.add_argument("--mode", choices=("replay", "mpc", "rl", "adaptive"),
                   help="solver mode (default: solve.mode of the config, mpc); adaptive: per "
                   "chunk replay, else MPC, else RL")
    p.add_argument("--checkpoint", metavar="DIR",
                   help="chunk checkpoints of MPC / RL / adaptive (default: OUT/.chunks; a "
                   "killed solve started again resumes after its last committed chunk)")
    _add_upstream_args(p)
    p.add_argument("--out", metavar="DIR", help="output folder (default: EPISODE/../<id>_solve)")
    _add_config_args(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("render", help="the robot observation video: remove the human, "
                       "render the robot at the executed trajectory, blend",
                       description="The visual branch (docs/visual.md). Writes "
                       "observation.mp4, removed.mp4, states.npz, masks.npz, side_by_side.mp4 and "
                       "render.json; for a synthetic episode also metrics.json (PSNR / SSIM "
                       "of the removed region, human pixels left, visible-mask IoU, fps, "
                       "Fréchet distances) and real_robot.mp4.")
    p.add_argument("episode", metavar="EPISODE", help="episode folder")
    p.add_argument("--trajectory", metavar="FILE",
                   help="the solver's solve.npz (default: EPISODE/../<id>_solve/solve.npz)")
    _add_upstream_args(p)
    p.add_argument("--no-truth", action="store_true",
                   help="skip the ground-truth metrics of a synthetic episode")
    p.add_argument("--out", metavar="DIR", help="output folder (default: EPISODE/../<id>_render)")
    _add_config_args(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("report", help="an HTML report of a dataset store (side-by-side "
                       "frames, metrics, links to the videos)")
    p.add_argument("store", metavar="STORE", help="dataset store folder or fsspec URL")
    p.add_argument("--out", metavar="FILE", help="report path (default: STORE/report.html; "
                   "required for a URL)")
    p.add_argument("--work", metavar="DIR", help="the convert run's --work folder, where the "
                   "videos are (default: STORE)")
    p.set_defaults(func=cmd_report, config=None, overrides=[])

    p = sub.add_parser("config", help="inspect the configuration")
    config_sub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    p = config_sub.add_parser("show", help="print the resolved configuration as YAML")
    _add_config_args(p)
    p.set_defaults(func=cmd_config_show)

    p = sub.add_parser("store", help="inspect or clean a dataset store")
    store_sub = p.add_subparsers(dest="store_command", metavar="ACTION", required=True)
    p = store_sub.add_parser("info", help="list the committed episodes of a store",
                             description="List the committed episodes of a dataset store.")
    p.add_argument("store", metavar="STORE", help="dataset store folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_config_args(p)
    p.set_defaults(func=cmd_store_info)
    p = store_sub.add_parser("gc", help="delete uncommitted and replaced write attempts",
                             description="Delete write attempts that no commit references "
                             "and that are older than the grace period.")
    p.add_argument("store", metavar="STORE", help="dataset store folder")
    p.add_argument("--grace-s", type=float, default=3600.0, metavar="S",
                   help="spare attempts younger than S seconds (in-flight writers; "
                   "default 3600)")
    _add_config_args(p)
    p.set_defaults(func=cmd_store_gc)

    p = sub.add_parser(
        "convert", help="convert episode folders into robot demonstrations (Prefect flow)",
        usage="egoengine convert PATH [PATH ...] --store STORE [--work DIR] [--config FILE] "
              "[--retries N] [--json] [key=value ...]",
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
        if args.func in (cmd_validate, cmd_store_info, cmd_store_gc):
            # These read no setting yet, but take --config/overrides like every command, so a
            # bad file or override fails the same way everywhere.
            load_config(args.config, args.overrides)
        return int(args.func(args))
    except UsageError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ConfigError as e:
        for line in e.problems:
            print(f"{prog}: config error: {line}", file=sys.stderr)
        return EXIT_USAGE


# ------------------------------------------------------------------------------ synth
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


# --------------------------------------------------------------------------- validate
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


# ------------------------------------------------------------------- twin / retarget
def _stage_out(args: argparse.Namespace, stage: str) -> Path:
    ep = Path(args.episode)
    if not ep.is_dir():
        raise UsageError(f"EPISODE {ep} is not a folder")
    out = Path(args.out) if args.out else ep.absolute().parent / f"{ep.absolute().name}_{stage}"
    check_output_folder(out)
    return out


def _stage_command(args: argparse.Namespace, stage: str, run, errors: tuple) -> int:
    """Shared body of the single-stage commands: config, output folder, ``run(cfg, out)``
    (returns the JSON summary), one line on stderr and exit 1 for the stage's ``errors``."""
    cfg = load_config(args.config, args.overrides)
    out = _stage_out(args, stage)
    try:
        summary = run(cfg, out)
    except errors as e:
        print(f"egoengine {stage}: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    print(json.dumps(summary, indent=2, default=str))
    return EXIT_OK


def cmd_twin(args: argparse.Namespace) -> int:
    """``egoengine twin EPISODE``: twin.npz + twin.json (engine.twin)."""
    from engine.episode import EpisodeError, read_episode
    from engine.twin import TwinError, build_twin, write_twin

    return _stage_command(
        args, "twin",
        lambda cfg, out: write_twin(build_twin(read_episode(args.episode), cfg.twin), out),
        (EpisodeError, TwinError))


def cmd_retarget(args: argparse.Namespace) -> int:
    """``egoengine retarget EPISODE``: retarget.npz + retarget.json (engine.retarget)."""
    from engine.episode import EpisodeError
    from engine.retarget import RetargetError
    from engine.retarget.cli_entry import run_retarget

    return _stage_command(args, "retarget",
                          lambda cfg, out: run_retarget(args.episode, out, cfg.retarget,
                                                           robot=cfg.robot.name),
                          (EpisodeError, RetargetError))


def _add_upstream_args(p: argparse.ArgumentParser) -> None:
    """``--twin`` / ``--retarget`` of the commands that read those stages' artifacts."""
    p.add_argument("--twin", metavar="DIR", help="twin artifacts (default: EPISODE/../<id>_twin)")
    p.add_argument("--retarget", metavar="DIR",
                   help="retarget artifacts (default: EPISODE/../<id>_retarget)")


def _upstream_dirs(args: argparse.Namespace) -> tuple[Path, Path, Path]:
    """(episode, twin, retarget) folders: the options, else beside the episode."""
    ep = Path(args.episode).absolute()
    twin = Path(args.twin) if args.twin else ep.parent / f"{ep.name}_twin"
    ret = Path(args.retarget) if args.retarget else ep.parent / f"{ep.name}_retarget"
    return ep, twin, ret


def cmd_solve(args: argparse.Namespace) -> int:
    """``egoengine solve EPISODE``: solve.npz + solve.json + preview.mp4 (engine.solve)."""
    from engine.episode import EpisodeError
    from engine.sim import SceneError
    from engine.solve.cli_entry import run_solve

    ep, twin, ret = _upstream_dirs(args)
    progress = Progress()

    def run(cfg, out):
        try:
            return run_solve(ep, twin, ret, out, cfg, mode=args.mode, progress=progress,
                             checkpoint=args.checkpoint or Path(out) / ".chunks")
        finally:
            progress.close()

    return _stage_command(args, "solve", run, (EpisodeError, SceneError))


def cmd_render(args: argparse.Namespace) -> int:
    """``egoengine render EPISODE``: the visual branch (engine.visual)."""
    import warnings

    from engine.episode import EpisodeError
    from engine.sim import SceneError
    from engine.synth.truth import TruthError
    from engine.visual.run import RenderError, run_render

    ep, twin, ret = _upstream_dirs(args)
    traj = (Path(args.trajectory) if args.trajectory
            else ep.parent / f"{ep.name}_solve" / "solve.npz")
    progress = Progress()

    def run(cfg, out):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # they are in render.json and printed below
                s = run_render(ep, twin, ret, traj, out, cfg, progress=progress,
                               truth=False if args.no_truth else None)
        finally:
            progress.close()
        for w in s["warnings"]:
            print(f"egoengine render: warning: {w}", file=sys.stderr)
        return s

    return _stage_command(args, "render", run, (EpisodeError, SceneError, RenderError,
                                                 TruthError))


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


# ----------------------------------------------------------------------------- config
def cmd_config_show(args: argparse.Namespace) -> int:
    """``egoengine config show``: the resolved config as YAML on stdout."""
    cfg: EngineConfig = load_config(args.config, args.overrides)
    sys.stdout.write(yaml.safe_dump(dump_config(cfg), sort_keys=False,
                                    default_flow_style=None))
    return EXIT_OK


# ------------------------------------------------------------------------------ store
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
        _print_table(("id", "source", "task", "frames", "fps", "sr", "committed_at"),
                     [(e["id"], e["source"], e["task"], str(e["frames"]), f"{e['fps']:g}",
                       _format_sr(e["sr"]), e["committed_at"]) for e in info["episodes"]])
    return EXIT_OK


def _print_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    """Left-aligned columns separated by two spaces, on stdout."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for row in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())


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



# ---------------------------------------------------------------------------- convert
_OVERRIDE_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*=")


def split_paths_and_overrides(items: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(paths, overrides)``: an item is an override when it reads ``dotted.key=value``
    and is not an existing path."""
    paths: list[str] = []
    overrides: list[str] = []
    for item in items:
        is_override = _OVERRIDE_RE.match(item) is not None and not os.path.exists(item)
        (overrides if is_override else paths).append(item)
    return paths, overrides


class _FinishedTasks(logging.Handler):
    """Feeds a :class:`Progress` bar from Prefect's task-run log: one step per stage task
    that reaches a final state (Completed, Cached, Failed); a stage whose upstream failed
    never runs, so a batch with failures ends short of the total."""

    def __init__(self, progress: Progress, total: int) -> None:
        super().__init__(logging.INFO)
        self.progress, self.total, self.done = progress, total, 0

    def emit(self, record: logging.LogRecord) -> None:
        if record.getMessage().startswith("Finished in state"):
            self.done += 1
            self.progress(min(self.done, self.total), self.total, "convert: stages")


def cmd_convert(args: argparse.Namespace) -> int:
    """``egoengine convert PATH... --store STORE``: checks, then the flow, then the table."""
    if args.retries < 0:
        raise UsageError(f"--retries must be >= 0, got {args.retries}")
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
    except ImportError as e:
        print(f"egoengine convert: error: the convert flow is not available: {e}",
              file=sys.stderr)
        return EXIT_FAILED

    params = ConvertParams(videos=paths, store=store, work=args.work, config=args.config,
                           overrides=overrides, retries=args.retries)
    if args.dask < 0:
        raise UsageError(f"--dask must be >= 0, got {args.dask}")
    flow_fn = with_dask(args.dask) if args.dask else convert
    progress = Progress()
    counter = _FinishedTasks(progress, total=len(paths) * len(CHAIN))
    task_log = logging.getLogger("prefect.task_runs")
    task_log.addHandler(counter)
    try:
        state = flow_fn(params, return_state=True)
    finally:
        task_log.removeHandler(counter)
        progress.close()
    rows = state.result(raise_on_failure=False)
    if not isinstance(rows, list):
        print(f"egoengine convert: error: the flow failed: {state.message or rows}",
              file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        _print_table(("episode", "status", "stages", "error"),
                     [(r["episode"], r["status"],
                       ", ".join(f"{k}={v}" for k, v in r["stages"].items()),
                       r["error"] or "") for r in rows])
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        print(f"egoengine convert: {r['path']}: {r['error']}", file=sys.stderr)
    return EXIT_FAILED if failed else EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
