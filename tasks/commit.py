"""The commit task: ``engine.pipeline.COMMIT`` as a cached, retried Prefect task."""

from __future__ import annotations

from engine.pipeline import COMMIT

from .stages import stage_task

__all__ = ["commit"]

commit = stage_task(COMMIT)
