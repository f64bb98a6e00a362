"""The retarget task: ``engine.pipeline.RETARGET`` as a cached, retried Prefect task."""

from __future__ import annotations

from engine.pipeline import RETARGET

from .stages import stage_task

__all__ = ["retarget"]

retarget = stage_task(RETARGET)
