"""The solve task: ``engine.pipeline.SOLVE`` as a cached, retried Prefect task."""

from __future__ import annotations

from engine.pipeline import SOLVE

from .stages import stage_task

__all__ = ["solve"]

solve = stage_task(SOLVE)
