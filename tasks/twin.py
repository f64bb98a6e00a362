"""The twin task: ``engine.pipeline.TWIN`` as a cached, retried Prefect task."""

from __future__ import annotations

from engine.pipeline import TWIN

from .stages import stage_task

__all__ = ["twin"]

twin = stage_task(TWIN)
