"""``mujoco.mjx`` without its start-up noise on a machine without ``warp-lang``.

``mujoco.mjx`` (imported by brax too) prints "Failed to import warp: ..." and "Failed to
import mujoco_warp: ..." to stdout whenever warp-lang is missing. The CPU, MJX and RL
paths do not need Warp, and on a CPU worker (installed without the ``gpu`` extra) those
lines read like errors in every solver process's log. :func:`import_mjx` imports the module
with stdout captured in that case only; with warp-lang installed it is a plain import.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys
from types import ModuleType


def import_mjx() -> ModuleType:
    """``mujoco.mjx``; its warp-missing prints are swallowed (module docs)."""
    quiet = "mujoco.mjx" not in sys.modules and importlib.util.find_spec("warp") is None
    with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
        from mujoco import mjx
    return mjx
