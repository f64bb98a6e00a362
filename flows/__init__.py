"""Prefect flows: short, and read like the pipeline diagram. ``convert`` turns episode
folders into robot demonstrations (see flows/convert.py for the DAG and what is wired);
``flows.train`` trains a policy on a store's episodes and ``flows.evaluate`` evaluates one
closed loop in the synthetic world; ``flows.export`` exports a store as LeRobot v3 or
Diffusion Policy (import them from there).

``flows.cli`` adds ``egoengine convert``, ``egoengine train`` and ``egoengine evaluate`` to
the command line. The flow's names below load on
first use, so importing ``flows.cli`` (every ``egoengine`` call does) does not import Prefect.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["CHAIN", "ConvertParams", "convert"]


def __getattr__(name: str) -> Any:
    """``flows.CHAIN`` / ``flows.ConvertParams`` / ``flows.convert``, from flows.convert."""
    if name in __all__:
        module = importlib.import_module("flows.convert")
        # as the eager ``from .convert import convert`` did: the name ``convert`` is the flow,
        # not the submodule the import just bound to it
        globals().update({n: getattr(module, n) for n in __all__})
        return globals()[name]
    raise AttributeError(f"module 'flows' has no attribute {name!r}")
