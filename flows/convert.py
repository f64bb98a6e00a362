"""The convert flow: egocentric episode folders -> robot demonstrations, one chain per video.

The per-video DAG (each stage is one line in ``CHAIN``)::

    ingest ──► twin ──► retarget ──► solve ──► render/blend ──► commit
    (check)    (depth,  (mink IK)    (Replay   (inpaint,         (into the
               masks,                or MPC on robot render,     dataset
               poses)                rollouts) blend)            store)

Every stage is a cached task (``tasks/``): re-running on the same videos recomputes nothing
that finished, a bad video fails alone, and the flow returns one row per episode (also
published as the table artifact ``convert-episodes``, with a progress artifact
``convert-progress`` updated as episodes finish). The flow run ends Failed when any episode
failed, so it can be retried from the UI; only unfinished stages run again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import Task, flow, get_run_logger
from prefect.artifacts import (create_progress_artifact, create_table_artifact,
                               update_progress_artifact)
from prefect.futures import PrefectFuture, as_completed
from prefect.states import Failed, State
from pydantic import BaseModel, Field, model_validator

from engine.config import EngineConfig, StoreConfig, load_config
from engine.pipeline import Manifest
from engine.store.store import DatasetStore, is_url
from tasks.commit import commit
from tasks.ingest import ingest
from tasks.render import render
from tasks.retarget import retarget
from tasks.solve import solve
from tasks.stages import for_store, stage_of
from tasks.twin import twin

__all__ = ["CHAIN", "ConvertParams", "convert", "convert_dask", "episode_row", "submit_chain",
           "with_dask"]

#: The per-video stage chain, in DAG order. A stage reads the outputs its engine Stage names
#: in ``inputs`` ("episode" is the episode folder itself).
CHAIN: list[Task[..., Manifest]] = [
    ingest,  # validate the folder, record id/task/frames/content hash
    twin,  # depth, masks, object 6D poses, alignment             (engine/twin)
    retarget,  # human -> XHand reference trajectory, mink IK     (engine/retarget)
    solve,  # Replay / MPC / RL / adaptive on simulator rollouts   (engine/solve)
    render,  # human removal + robot render + blend               (engine/visual)
    commit,  # write the episode into the dataset store           (engine/store)
]


class ConvertParams(BaseModel):
    """Parameters of :func:`convert` (the Prefect UI shows them as a form)."""

    videos: list[str] = Field(min_length=1, description="episode folders to convert")
    store: str = Field(description="dataset store: a folder, or an fsspec URL such as "
                                   "s3://bucket/prefix")
    work: str | None = Field(default=None, description="folder for the stage artifacts and "
                             "Prefect's result records (default: the store folder; required "
                             "when the store is a URL)")
    config: str | None = Field(default=None, description="YAML preset (default: built-in)")
    overrides: list[str] = Field(default_factory=list,
                                 description="dotted key=value overrides, e.g. synth.fps=15")
    retries: int = Field(default=1, ge=0, description="retries per stage (transient errors)")
    retry_delay_s: float = Field(default=10.0, ge=0, description="seconds between retries")

    @model_validator(mode="after")
    def _work_for_a_url(self) -> "ConvertParams":
        if is_url(self.store) and not self.work:
            raise ValueError(f"store {self.store} is a URL: give work, a local or shared "
                             "folder for the stage artifacts")
        return self


def submit_chain(chain: list[Task[..., Manifest]], episode: str, cfg: EngineConfig,
                 work: str) -> dict[str, PrefectFuture[Manifest]]:
    """Submit every stage of one video (artifacts under ``work``); each waits for the
    upstream outputs it reads."""
    outputs: dict[str, Any] = {"episode": episode}
    futures: dict[str, PrefectFuture[Manifest]] = {}
    for stage_task in chain:
        stage = stage_of(stage_task)
        inputs = {name: outputs[name] for name in stage.inputs}
        futures[stage.name] = outputs[stage.name] = stage_task.submit(
            inputs, cfg, work, label=Path(episode).name)
    return futures


@flow(name="convert")
def convert(params: ConvertParams) -> list[dict[str, Any]] | State[Any]:
    """Run the stage chain on every video (fanned out); returns one row per episode."""
    logger = get_run_logger()
    cfg = load_config(params.config, params.overrides)
    store = params.store.rstrip("/") if is_url(params.store) else str(
        Path(params.store).resolve())
    work = str(Path(params.work).resolve()) if params.work else store
    if work != store:  # the commit stage writes the store, the rest stays in work
        cfg = cfg.model_copy(update={"store": StoreConfig(url=store)})
    DatasetStore(store, create=True)  # an existing dataset store or a new, empty one
    chain = [for_store(t, work, retries=params.retries, retry_delay_s=params.retry_delay_s)
             for t in CHAIN]
    videos = [str(Path(v).resolve()) for v in params.videos]
    runs = [submit_chain(chain, video, cfg, work) for video in videos]

    n = len(videos)
    progress = create_progress_artifact(0.0, key="convert-progress",
                                        description=f"0/{n} episodes finished")
    last = {list(futures.values())[-1]: i for i, futures in enumerate(runs)}
    rows: list[dict[str, Any] | None] = [None] * n
    for done, future in enumerate(as_completed(list(last)), start=1):
        i = last[future]
        row = rows[i] = episode_row(videos[i], runs[i])
        logger.info("[%d/%d] %s: %s%s", done, n, row["episode"], row["status"],
                    f" ({row['error']})" if row["error"] else "")
        update_progress_artifact(progress, 100.0 * done / n,
                                 description=f"{done}/{n} episodes finished")
    table = [r for r in rows if r is not None]
    create_table_artifact(
        [{"episode": r["episode"], "status": r["status"], "solved": _solved_text(r),
          "stages": _stages_text(r), "error": r["error"] or "", "path": r["path"]}
         for r in table],
        key="convert-episodes", description=f"convert: {n} episodes")
    failed = [r["episode"] for r in table if r["status"] == "failed"]
    if failed:
        return Failed(message=f"{len(failed)} of {n} episodes failed: {', '.join(failed)}",
                      data=table)
    return table


def with_dask(workers: int = 2) -> Any:
    """The convert flow with its stage tasks fanned out over a local Dask cluster of
    ``workers`` processes (one thread each) instead of threads in the flow's process: for a
    big batch on one many-core worker. (``prefect_dask.DaskTaskRunner``; pass
    ``address=`` to its constructor to use an existing cluster.)"""
    from prefect_dask import DaskTaskRunner

    return convert.with_options(
        name="convert-dask", task_runner=DaskTaskRunner(cluster_kwargs=dict(
            n_workers=workers, processes=True, threads_per_worker=1)))


#: Deployment entrypoint (prefect.yaml ``convert-dask``): :func:`with_dask` with 2 workers.
convert_dask = with_dask(2)


def episode_row(video: str, futures: dict[str, PrefectFuture[Manifest]]) -> dict[str, Any]:
    """One result row: episode, path, status ("ok" / "cached" / "failed"), the first error,
    each stage's final Prefect state name and each committed stage's key."""
    stages: dict[str, str] = {}
    keys: dict[str, str] = {}
    solve: dict[str, Any] | None = None
    render: dict[str, Any] | None = None
    error: str | None = None
    episode = Path(video).name
    for name, future in futures.items():
        future.wait()
        state = future.state
        stages[name] = state.name or state.type.value
        if state.is_completed():
            manifest = future.result()
            keys[name] = manifest["key"]
            if name == "ingest":
                episode = manifest["summary"]["id"]
            elif name == "solve":
                sm = manifest["summary"]
                solve = {k: sm.get(k) for k in ("mode", "success", "step", "reward", "cost",
                                                "sim_steps")}
            elif name == "render":
                rm = manifest["summary"]
                render = {"fps": rm.get("fps"),
                          "robot_visible_frames": rm.get("robot_visible_frames"),
                          **{k: v for k, v in (rm.get("metrics") or {}).items()
                             if k in ("removed_psnr_db", "visible_mask_iou")}}
        elif error is None:
            error = f"{name}: {_failure_text(state)}"
    if error is not None:
        status = "failed"
    elif all(s == "Cached" for s in stages.values()):
        status = "cached"
    else:
        status = "ok"
    return {"episode": episode, "path": video, "status": status, "error": error,
            "stages": stages, "keys": keys, "solve": solve, "render": render}


def _failure_text(state: State[Any]) -> str:
    """The exception of a failed state as one line ``Type: message``, else the state's
    message (a multi-line message, e.g. one line per episode problem, is joined by "; ")."""
    exc = state.result(raise_on_failure=False)
    if isinstance(exc, BaseException):
        text = f"{type(exc).__name__}: {exc}"
    else:
        text = state.message or state.name or "did not finish"
    first, *rest = [line.strip() for line in text.splitlines() if line.strip()] or [text]
    return " ".join([first, "; ".join(rest)]) if rest else first


def _solved_text(row: dict[str, Any]) -> str:
    s = row.get("solve")
    if not s:
        return ""
    verdict = "success" if s["success"] else f"terminated at {100 * s['step']:.0f}%"
    return f"{s['mode']}: {verdict}, reward {s['reward']:.2f}"


def _stages_text(row: dict[str, Any]) -> str:
    return ", ".join(f"{name}={state}" for name, state in row["stages"].items())
