"""Exports of a dataset store to the formats robot-learning stacks load (no Prefect):

* :func:`export_lerobot` — a LeRobot dataset v3.0 folder (parquet + H.264 MP4 + meta),
  :mod:`engine.export.lerobot`;
* :func:`export_diffusion_policy` — a Diffusion Policy ReplayBuffer (zarr format 2),
  :mod:`engine.export.diffusion_policy`.

Both take the store (a :class:`~engine.store.DatasetStore` or its path) and optional episode
ids, write into a hidden partial folder and rename it to the output when done
(:mod:`engine.export.common`). :func:`plan_export` gives an export's cache key
(:mod:`engine.export.plan`). Layouts: docs/formats.md ("Exports"). pyarrow / PyAV / zarr
load on first use.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from .common import EXPORT_VERSION, ExportError, check_out, select_episodes
from .plan import FORMATS, ExportPlan, output_matches, plan_export, read_export_record, run_export

_LAZY = {"export_lerobot": "lerobot", "export_diffusion_policy": "diffusion_policy",
         "VideoOptions": "video"}

__all__ = ["EXPORT_VERSION", "FORMATS", "ExportError", "ExportPlan", "check_out",
           "output_matches", "plan_export", "read_export_record", "run_export",
           "select_episodes", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'engine.export' has no attribute {name!r}")
    return getattr(import_module(f".{module}", __name__), name)
