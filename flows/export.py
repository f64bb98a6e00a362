"""The export flow: episodes of a dataset store -> a LeRobot v3 folder or a Diffusion Policy
zarr, startable from the Prefect UI after a conversion.

    plan (select episodes, key) ──► export (one cached task) ──► out (+ export-summary artifact)
    (engine.export.plan_export)     (engine.export.run_export)

The task's cache key is the engine's export key (the selected episodes' committed attempts,
the format and its options, the output path, ``EXPORT_VERSION``): a re-run with the same key
shows **Cached** and writes nothing, as long as ``out`` still holds that export (its
recorded episodes and attempts match); otherwise it runs again. A store that gained or
re-committed episodes gives a new key; writing over the previous export then needs
``overwrite``.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import CachePolicy
from prefect.context import TaskRunContext
from prefect.results import get_result_store
from prefect.states import State
from pydantic import BaseModel, Field, model_validator

from engine.export import ExportPlan, output_matches, plan_export, run_export
from engine.store.store import is_url
from tasks.stages import RESULTS_DIR, _retry_unless_permanent

__all__ = ["ExportCachePolicy", "ExportParams", "export", "export_task"]


class ExportParams(BaseModel):
    """Parameters of :func:`export` (the Prefect UI shows them as a form)."""

    store: str = Field(description="dataset store: a folder, or an fsspec URL such as "
                       "s3://bucket/prefix")
    format: Literal["lerobot", "diffusion-policy"] = Field(
        default="lerobot", description="lerobot: a LeRobot dataset v3.0 folder; "
        "diffusion-policy: a Diffusion Policy ReplayBuffer zarr (format 2)")
    out: str = Field(description="output folder (LeRobot) or PATH.zarr (Diffusion Policy); "
                     "missing or empty unless overwrite")
    episodes: list[str] = Field(default_factory=list,
                                description="only these episode ids, in this order "
                                "(empty: all, sorted by id)")
    repo_id: str | None = Field(default=None, description="LeRobot only: the dataset's "
                                "name (default egoengine/<store folder name>)")
    crf: int = Field(default=18, ge=0, le=51, description="LeRobot only: H.264 quality, "
                     "0 lossless .. 51")
    preset: Literal["ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                    "slower", "veryslow"] = Field(
        default="ultrafast", description="LeRobot only: x264 speed preset (slower: smaller "
        "files)")
    overwrite: bool = Field(default=False, description="replace a non-empty out (only once "
                            "the new export is complete)")
    work: str | None = Field(default=None, description="folder for Prefect's result records "
                             "(default: the store folder; required when the store is a URL)")
    retries: int = Field(default=1, ge=0, description="retries after a transient error")

    @model_validator(mode="after")
    def _work_for_a_url(self) -> ExportParams:
        if is_url(self.store) and not self.work:
            raise ValueError(f"store {self.store} is a URL: give work, a local or shared "
                             "folder for Prefect's result records")
        return self


@dataclass
class ExportCachePolicy(CachePolicy):
    """Prefect cache policy whose key is the engine's export key (``export-<key>``)."""

    def compute_key(self, task_ctx: TaskRunContext, inputs: dict[str, Any],
                    flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        plan: ExportPlan = inputs["plan"]
        prefect_key = f"export-{plan.key}"
        if not output_matches(plan) and get_result_store().exists(prefect_key):
            # a result whose output is gone or was replaced: export again
            return f"{prefect_key}-rerun-{uuid.uuid4().hex}"
        return prefect_key


@task(name="export", task_run_name="export[{plan.format}]", cache_policy=ExportCachePolicy(),
      persist_result=True, result_serializer="json",
      retry_condition_fn=_retry_unless_permanent)
def export_task(plan: ExportPlan, overwrite: bool = False) -> dict[str, Any]:
    """Write one export; returns its summary (no arrays)."""
    summary = run_export(plan, overwrite=overwrite)
    get_run_logger().info("exported %d episodes (%d frames) as %s to %s in %.1f s",
                          summary["episodes"], summary["frames"], plan.format, plan.out,
                          summary["seconds"])
    return summary


def summary_markdown(summary: dict[str, Any]) -> str:
    """The ``export-summary`` artifact."""
    lines = [f"# Export ({summary['format']})", "", f"- out: `{summary['out']}`",
             f"- episodes: {summary['episodes']}, frames: {summary['frames']}",
             f"- status: {summary['status']}, {summary['seconds']} s", f"- key: "
             f"`{summary['key'][:16]}`"]
    return "\n".join(lines) + "\n"


@flow(name="export")
def export(params: ExportParams) -> dict[str, Any] | State[Any]:
    """Export the selected episodes of the store; returns the summary (``status``: ok or
    cached)."""
    store = params.store.rstrip("/") if is_url(params.store) else str(
        Path(params.store).resolve())
    work = Path(params.work).resolve() if params.work else Path(store)
    plan = plan_export(store, params.format, params.out, params.episodes or None,
                       repo_id=params.repo_id, crf=params.crf, preset=params.preset)  # bad inputs fail here
    get_run_logger().info("exporting %d episodes (%d frames) of %s as %s, key %s",
                          len(plan.episodes), plan.frames, store, plan.format, plan.key[:12])
    run = export_task.with_options(result_storage=work / RESULTS_DIR, retries=params.retries)
    state = run(plan, params.overwrite, return_state=True)
    if not state.is_completed():
        return state
    summary = dict(state.result())
    summary["status"] = "cached" if state.name == "Cached" else "ok"
    create_markdown_artifact(summary_markdown(summary), key="export-summary",
                             description=f"export: {summary['episodes']} episodes as "
                             f"{plan.format}")
    return summary
