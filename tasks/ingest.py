"""The ingest task: ``engine.pipeline.ingest`` as a cached, retried Prefect task."""

from __future__ import annotations

from engine.pipeline import INGEST

from .stages import stage_task

__all__ = ["ingest"]

#: ``ingest({"episode": folder}, cfg, store, label) -> manifest``
ingest = stage_task(INGEST)
