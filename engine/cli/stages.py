"""``egoengine twin | retarget | solve | render``: one pipeline stage on one episode folder,
its artifacts written beside the episode (docs/formats.md)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from engine.cli import (EXIT_FAILED, EXIT_OK, Progress, SubParsers, UsageError,
                        add_config_args, check_output_folder)
from engine.config import EngineConfig, load_config


def register(sub: SubParsers) -> None:
    """Add ``twin``, ``retarget``, ``solve`` and ``render`` to the subparsers ``sub``."""
    for name, helptext in (("twin", "build the digital twin of an episode (depth, masks, "
                                     "object poses, alignment)"),
                           ("retarget", "retarget the human hand(s) of an episode to the robot hand (robot.name)")):
        p = sub.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:]
                           + ". Writes the stage artifacts documented in docs/formats.md.")
        p.add_argument("episode", metavar="EPISODE", help="episode folder")
        p.add_argument("--out", metavar="DIR",
                       help=f"output folder (default: EPISODE/../<id>_{name})")
        add_config_args(p)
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
    add_config_args(p)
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
    add_config_args(p)
    p.set_defaults(func=cmd_render)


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


def _stage_out(args: argparse.Namespace, stage: str) -> Path:
    ep = Path(args.episode)
    if not ep.is_dir():
        raise UsageError(f"EPISODE {ep} is not a folder")
    out = Path(args.out) if args.out else ep.absolute().parent / f"{ep.absolute().name}_{stage}"
    check_output_folder(out)
    return out


def _stage_command(args: argparse.Namespace, stage: str,
                   run: Callable[[EngineConfig, Path], dict[str, Any]],
                   errors: tuple[type[Exception], ...]) -> int:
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


def cmd_solve(args: argparse.Namespace) -> int:
    """``egoengine solve EPISODE``: solve.npz + solve.json + preview.mp4 (engine.solve)."""
    from engine.episode import EpisodeError
    from engine.sim import SceneError
    from engine.solve.cli_entry import run_solve

    ep, twin, ret = _upstream_dirs(args)
    progress = Progress()

    def run(cfg: EngineConfig, out: Path) -> dict[str, Any]:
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

    def run(cfg: EngineConfig, out: Path) -> dict[str, Any]:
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
