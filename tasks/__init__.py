"""Prefect tasks: thin wrappers around engine stages (cache keys, retries). The pure
library is ``engine/``; ``stages.stage_task`` turns an engine Stage into a task."""

from .ingest import ingest
from .stages import RESULTS_DIR, StageCachePolicy, for_store, stage_of, stage_task

__all__ = ["RESULTS_DIR", "StageCachePolicy", "for_store", "ingest", "stage_of", "stage_task"]
