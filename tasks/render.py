"""The render task: ``engine.pipeline.RENDER`` as a cached, retried Prefect task."""

from __future__ import annotations

from engine.pipeline import RENDER

from .stages import stage_task

__all__ = ["render"]

render = stage_task(RENDER)
