"""``egoengine config show``: the resolved configuration."""

from __future__ import annotations

import argparse
import sys

import yaml

from engine.cli import EXIT_OK, SubParsers, add_config_args
from engine.config import EngineConfig, dump_config, load_config


def register(sub: SubParsers) -> None:
    """Add ``config show`` to the subparsers ``sub``."""
    p = sub.add_parser("config", help="inspect the configuration")
    config_sub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    p = config_sub.add_parser("show", help="print the resolved configuration as YAML")
    add_config_args(p)
    p.set_defaults(func=cmd_config_show)


def cmd_config_show(args: argparse.Namespace) -> int:
    """``egoengine config show``: the resolved config as YAML on stdout."""
    cfg: EngineConfig = load_config(args.config, args.overrides)
    sys.stdout.write(yaml.safe_dump(dump_config(cfg), sort_keys=False,
                                    default_flow_style=None))
    return EXIT_OK
