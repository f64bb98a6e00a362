"""The per-video pipeline as pure stages (no Prefect): ``Stage``, ``run_stage`` and the
stages themselves. Orchestration (retries, fan-out, the UI) lives in ``tasks/`` and
``flows/``; see docs/formats.md ("Stage artifacts").

Stages, in DAG order::

    ingest ──► twin ──► retarget ──► solve ──► render/blend ──► commit
"""

from .action import RETARGET, SOLVE, TWIN
from .ingest import INGEST, ingest
from .visual import COMMIT, RENDER
from .stage import (Manifest, Stage, StageContext, StageInput, StageInputError, config_section,
                    input_hash, run_stage, stage_cache_key)

__all__ = ["COMMIT", "INGEST", "RENDER", "RETARGET", "SOLVE", "TWIN", "Manifest", "Stage", "StageContext", "StageInput", "StageInputError",
           "config_section", "ingest", "input_hash", "run_stage", "stage_cache_key"]
