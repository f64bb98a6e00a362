"""The convert flow in Prefect's ephemeral mode (tests/conftest.py points PREFECT_HOME at a
temp folder): a re-run is Cached, keys follow content not paths, a bad folder fails alone,
artifacts are committed manifest-last, and the ``egoengine convert`` command.

Two tiny synthetic episodes are made once per module, and converted once into a store
(``converted``); each test works on copies.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import pytest

from prefect import flow

from engine.artifacts import IngestArtifact
from engine.cli import main
from engine.config import EngineConfig, SynthConfig
from engine.episode import VideoWriter, read_video, validate_episode
from engine.pipeline import Stage, StageContext
from engine.store.artifacts import MANIFEST, ArtifactStore
from engine.store.hashing import hash_file
from flows.convert import ConvertParams, convert, episode_row, submit_chain
from tasks.ingest import ingest
from tasks.stages import for_store, stage_task

# Prefect's server imports fastapi, which warns about an opentelemetry rename: not ours.
pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry._logs module:DeprecationWarning")

REPO = Path(__file__).resolve().parents[1]
TINY = SynthConfig(width=96, height=72, preview=False, write_stereo=False,
                   write_object_poses=True)
STAGES = ("ingest", "twin", "retarget", "solve", "render", "commit")
#: keep the flow tests quick: replay instead of MPC, no videos, no truth metrics
FAST = ("solve.mode=replay", "solve.preview=false", "retarget.overlay_video=false",
        "visual.preview=false", "visual.measure=false")


def all_(state: str) -> dict[str, str]:
    return {s: state for s in STAGES}


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two synthetic episode folders, made once (about 10 s)."""
    from engine.synth.generate import synthesize

    root = tmp_path_factory.mktemp("episodes")
    out = {"mustard": root / "mustard", "hammer": root / "hammer"}
    synthesize("mustard", 0, out["mustard"], TINY, seconds=5.7)
    synthesize("hammer", 1, out["hammer"], TINY)
    return out


def copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)  # copy2: modification times are kept
    return dst


class Converted(NamedTuple):
    store: Path  # never changed: tests copy it
    rows: dict[str, dict]  # {"a": mustard's row, "b": hammer's}
    folders: dict[str, Path]


@pytest.fixture(scope="module")
def converted(sources: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Converted:
    """Both sources (mustard as ``a``, hammer as ``b``) converted once on threads into one
    store, the first run most tests start from; a test copies the store to change it."""
    root = tmp_path_factory.mktemp("converted")
    a, b = copy(sources["mustard"], root / "a"), copy(sources["hammer"], root / "b")
    state, rows = run([a, b], root / "store")
    assert state.is_completed(), rows
    return Converted(root / "store", rows, {"a": a, "b": b})


def run(videos: list[Path], store: Path, *overrides: str) -> tuple[Any, dict[str, dict]]:
    """Run the flow; ``(final state, {folder name: row})``."""
    params = ConvertParams(videos=[str(v) for v in videos], store=str(store),
                           overrides=[*FAST, *overrides], retries=0)
    state = convert(params, return_state=True)
    rows = state.result(raise_on_failure=False)
    assert isinstance(rows, list), rows
    return state, {Path(r["path"]).name: r for r in rows}


def test_rerun_is_cached(converted: Converted, tmp_path: Path) -> None:
    a, b = converted.folders["a"], converted.folders["b"]
    store, rows = copy(converted.store, tmp_path / "store"), converted.rows
    assert [rows[n]["status"] for n in "ab"] == ["ok", "ok"]
    assert [rows[n]["stages"] for n in "ab"] == [all_("Completed")] * 2
    assert rows["a"]["solve"]["mode"] == "replay" and rows["a"]["solve"]["sim_steps"] > 100
    # commit: both episodes are in the dataset store, with observation frames and masks
    from engine.store.store import DatasetStore
    ds = DatasetStore(store)
    infos = {e.id: e for e in ds.episodes()}
    assert set(infos) == {rows["a"]["episode"], rows["b"]["episode"]}
    assert rows["a"]["render"]["robot_visible_frames"] > 0
    assert rows["a"]["episode"] == "mustard_seed0" and rows["b"]["episode"] == "hammer_seed1"
    from engine.report import write_report
    page = write_report(store).read_text()  # STORE/report.html, videos from STORE/artifacts
    assert "2 committed episodes" in page and "observation.mp4</a>" in page
    artifacts = ArtifactStore(store)
    manifest = artifacts.lookup("ingest", rows["a"]["keys"]["ingest"])
    assert manifest is not None and manifest["summary"]["frames"] == 172

    # an override of a section ingest does not read changes nothing for it
    state, again = run([a, b], store, "synth.fps=15")
    assert state.is_completed()
    assert [again[n]["status"] for n in "ab"] == ["cached", "cached"]
    assert [again[n]["stages"] for n in "ab"] == [all_("Cached")] * 2
    assert [again[n]["keys"] for n in "ab"] == [rows[n]["keys"] for n in "ab"]

    # a solver setting recomputes solve only, never twin or retarget
    state, solver = run([a], store, "solve.objective.contact_bonus=0.5")
    assert solver["a"]["stages"] == {**all_("Cached"), "solve": "Completed",
                                     "render": "Completed", "commit": "Completed"}
    assert solver["a"]["keys"]["twin"] == rows["a"]["keys"]["twin"]
    assert solver["a"]["keys"]["solve"] != rows["a"]["keys"]["solve"]


def test_same_bytes_at_another_path_are_cached(sources: dict[str, Path], converted: Converted,
                                               tmp_path: Path) -> None:
    store = copy(converted.store, tmp_path / "store")  # mustard converted from a/
    moved = copy(sources["mustard"], tmp_path / "elsewhere" / "there")
    shutil.rmtree(moved / "gt")  # ground truth never enters the key
    _, second = run([moved], store)
    assert second["there"]["stages"] == all_("Cached")
    assert second["there"]["keys"] == converted.rows["a"]["keys"]


def test_changed_video_bytes_rerun_ingest(sources: dict[str, Path], converted: Converted,
                                          tmp_path: Path) -> None:
    folder = copy(sources["mustard"], tmp_path / "ep")
    store = copy(converted.store, tmp_path / "store")  # mustard's unchanged bytes converted
    first = {"ep": converted.rows["a"]}
    frames = read_video(folder / "rgb.mp4")
    frames[0, 0, 0] = 255 - frames[0, 0, 0]  # one pixel of one frame
    with VideoWriter(folder / "rgb.mp4", 30.0, frames.shape[2], frames.shape[1]) as w:
        for frame in frames:
            w.write(frame)
    assert validate_episode(folder) == []
    _, second = run([folder], store)
    assert second["ep"]["stages"] == all_("Completed")
    assert second["ep"]["keys"]["ingest"] != first["ep"]["keys"]["ingest"]


def test_a_broken_folder_fails_alone(sources: dict[str, Path], tmp_path: Path) -> None:
    good_a, good_b = (copy(sources["mustard"], tmp_path / "good_a"),
                      copy(sources["hammer"], tmp_path / "good_b"))
    broken = copy(sources["hammer"], tmp_path / "broken")
    (broken / "hands.npz").unlink()
    state, rows = run([good_a, broken, good_b], tmp_path / "store")
    assert state.is_failed() and "1 of 3 episodes failed: broken" in state.message
    assert rows["broken"]["status"] == "failed"
    assert rows["broken"]["stages"] == {**all_("NotReady"), "ingest": "Failed"}
    assert "EpisodeError" in rows["broken"]["error"] and "hands.npz" in rows["broken"]["error"]
    assert [rows[n]["status"] for n in ("good_a", "good_b")] == ["ok", "ok"]


def test_artifact_is_committed_manifest_last(sources: dict[str, Path], converted: Converted,
                                             tmp_path: Path) -> None:
    store = copy(converted.store, tmp_path / "store")  # mtimes kept
    key = converted.rows["a"]["keys"]["ingest"]
    folder = ArtifactStore(store).path("ingest", key)
    manifest = json.loads((folder / MANIFEST).read_text())
    files = (IngestArtifact.EPISODE, IngestArtifact.SUMMARY)
    assert sorted(p.name for p in folder.iterdir()) == sorted([*files, MANIFEST])
    assert manifest["files"] == {n: hash_file(folder / n) for n in files}
    last = (folder / MANIFEST).stat().st_mtime_ns
    assert all((folder / n).stat().st_mtime_ns <= last for n in manifest["files"])
    assert IngestArtifact.read(folder).summary == manifest["summary"]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]

    # artifacts deleted by hand: Prefect's record is stale, the stage runs again
    shutil.rmtree(store / "artifacts")
    _, again = run([copy(sources["mustard"], tmp_path / "ep")], store)
    assert again["ep"]["stages"] == all_("Completed")
    assert ArtifactStore(store).lookup("ingest", key) is not None


def test_store_on_object_storage(sources: dict[str, Path], tmp_path: Path,
                                 s3_bucket: str) -> None:
    """``store`` an s3:// URL (a local S3-compatible server), the stage artifacts in a
    local ``work`` folder. The store URL is part of commit's key only: a second store fed
    from the same work folder runs commit alone."""
    from engine.store.store import DatasetStore

    ep, work = copy(sources["mustard"], tmp_path / "ep"), tmp_path / "work"
    with pytest.raises(ValueError, match="is a URL: give work"):
        ConvertParams(videos=[str(ep)], store=f"{s3_bucket}/flow")

    def go(url: str) -> dict[str, Any]:
        params = ConvertParams(videos=[str(ep)], store=url, work=str(work),
                               overrides=list(FAST), retries=0)
        rows = convert(params, return_state=True).result(raise_on_failure=False)
        assert isinstance(rows, list), rows
        return rows[0]

    first = go(f"{s3_bucket}/flow-a")
    assert first["stages"] == all_("Completed"), first["error"]
    [info] = DatasetStore(f"{s3_bucket}/flow-a").episodes()
    assert info.id == "mustard_seed0" and info.frames == 172
    assert DatasetStore(f"{s3_bucket}/flow-a").open_episode(info.id).rgb.shape[0] == 172
    assert not (work / "store.json").exists()  # the store is not in the work folder
    assert ArtifactStore(work).lookup("render", first["keys"]["render"]) is not None
    from engine.report import write_report
    from engine.store.store import StoreError
    with pytest.raises(StoreError, match="give the report a local path"):
        write_report(f"{s3_bucket}/flow-a")
    page = write_report(f"{s3_bucket}/flow-a", tmp_path / "r.html", work).read_text()
    assert "1 committed episodes" in page and "mustard_seed0" in page
    assert "observation.mp4</a>" in page  # the videos found in the work folder
    second = go(f"{s3_bucket}/flow-b")
    assert second["stages"] == {**all_("Cached"), "commit": "Completed"}
    assert [e.id for e in DatasetStore(f"{s3_bucket}/flow-b").episodes()] == [info.id]


def test_cli_convert(sources: dict[str, Path], tmp_path: Path,
                     capsys: pytest.CaptureFixture[str]) -> None:
    good = copy(sources["mustard"], tmp_path / "good")
    broken = copy(sources["mustard"], tmp_path / "broken")
    (broken / "hands.npz").unlink()
    store = tmp_path / "store"
    assert main(["convert", str(good), str(broken), "--store", str(store), "--json",
                 *FAST]) == 1
    out, err = capsys.readouterr()
    rows = {r["episode"]: r for r in json.loads(out)}
    assert rows["mustard_seed0"]["status"] == "ok" and rows["broken"]["status"] == "failed"
    assert f"egoengine convert: {broken}: ingest: EpisodeError" in err and "hands.npz" in err
    # the stage bar, from the task runs' states in Prefect's API: 7 of 12 finish (ingest
    # fails, the rest of that chain stays NotReady), one line each (stderr is not a TTY)
    assert bar_lines(err) == ({f"{s}[good] Completed" for s in STAGES}
                              | {"ingest[broken] Failed"})
    assert progress_lines(err)[-1].startswith("[convert] 7/12 stages: ")
    assert main(["convert", str(good), "--store", str(store), "synth.fps=15", *FAST]) == 0
    out, err = capsys.readouterr()
    assert out.splitlines()[1].split()[:2] == ["mustard_seed0", "cached"]
    assert all(f"{s}=Cached" in out for s in STAGES)
    assert bar_lines(err) == {f"{s}[good] Cached" for s in STAGES}
    assert progress_lines(err)[-1].startswith("[convert] 6/6 stages: ")
    # usage errors: exit 2 before anything runs
    assert main(["convert", str(tmp_path / "nope"), "--store", str(store)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["convert", str(good), "--store", str(store), "synth.widht=3"]) == 2
    assert "unknown key" in capsys.readouterr().err
    assert main(["convert", str(good), "--store", "s3://bucket/ds"]) == 2
    assert "is a URL: give --work DIR" in capsys.readouterr().err


def progress_lines(err: str) -> list[str]:
    """The stage bar's lines in a command's stderr (Prefect's log lines are there too)."""
    return [line for line in err.splitlines() if line.startswith("[convert] ")]


def bar_lines(err: str) -> set[str]:
    """``{"<stage>[<episode>] <state>"}`` of the stage bar's lines (one per finished stage)."""
    lines = progress_lines(err)
    found = {line.split(": ", 1)[1].rsplit(" (", 1)[0] for line in lines}
    assert len(found) == len(lines), lines  # no stage reported twice
    return found


@pytest.mark.slow
def test_cli_convert_progress_on_dask(sources: dict[str, Path], tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """``--dask``: the stage tasks run in Dask worker processes, report their states to the
    same API, and the bar reads them there as it does for threads (about 2 min here)."""
    ep = copy(sources["hammer"], tmp_path / "ep")
    assert main(["convert", str(ep), "--store", str(tmp_path / "store"), "--dask", "2",
                 "--retries", "0", *FAST]) == 0
    out, err = capsys.readouterr()
    assert bar_lines(err) == {f"{s}[ep] Completed" for s in STAGES}
    assert progress_lines(err)[-1].startswith("[convert] 6/6 stages: commit[ep] Completed")
    assert out.splitlines()[1].split()[:2] == ["hammer_seed1", "ok"]


def test_stage_bar_reads_task_run_states() -> None:
    """The bar counts task runs in a final state (Completed, Cached, Failed), once each, per
    stage and per episode; on a terminal it redraws one line."""
    from uuid import uuid4

    from prefect.client.schemas.objects import TaskRun
    from prefect.states import Completed, Failed, Pending, Running

    from flows.progress import StageBar, state_counts

    flow_run = uuid4()

    def run(name: str, state: Any) -> TaskRun:
        return TaskRun(name=name, task_key=name, dynamic_key="0", flow_run_id=flow_run,
                       state=state)

    a_ingest, b_ingest = run("ingest[a]", Running()), run("ingest[b]", Failed())
    waiting = run("twin-1", Pending(name="NotReady"))
    stream = io.StringIO()
    bar = StageBar(["ingest", "twin"], episodes=2, stream=stream)
    bar.update([a_ingest, b_ingest, waiting])
    a_ingest.state = Completed()
    a_twin = run("twin[a]", Completed(name="Cached"))  # as Prefect marks a cache hit
    bar.update([a_ingest, b_ingest, waiting, a_twin])
    bar.update([a_ingest, b_ingest, waiting, a_twin])  # nothing new: nothing written
    bar.close()
    assert stream.getvalue().splitlines() == [
        "[convert] 1/4 stages: ingest[b] Failed (b: 1/2)",
        "[convert] 2/4 stages: ingest[a] Completed (a: 1/2)",
        "[convert] 3/4 stages: twin[a] Cached (a: 2/2)"]
    assert state_counts([a_ingest, b_ingest, waiting, a_twin]) == {
        ("ingest", "Completed"): 1, ("ingest", "Failed"): 1, ("twin", "NotReady"): 1,
        ("twin", "Cached"): 1}

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    bar = StageBar(["ingest", "twin"], episodes=2, stream=tty)
    bar.update([b_ingest])
    bar.update([b_ingest, a_ingest, a_twin])
    bar.close()
    assert tty.getvalue() == ("\r[convert] 1/4 stages (ingest 1/2, twin 0/2)"
                              "\r[convert] 3/4 stages (ingest 2/2, twin 1/2)\n")


def test_watcher_reads_every_task_run_page_by_page() -> None:
    """The watcher polls a flow run's task runs from the API in a background thread, from
    the moment the run starts: all of them, over several pages (pages of 16 here; by
    default the server's limit, 200)."""
    from prefect import task

    from flows.progress import TaskRunWatcher

    @task
    def square(i: int) -> int:
        return i * i

    polls: list[list[Any]] = []
    watcher = TaskRunWatcher(polls.append, interval_s=0.2, page_size=16)

    @flow(on_running=[watcher.hook()])
    def squares(n: int) -> list[int]:
        return [f.result() for f in square.map(range(n))]

    assert squares(41) == [i * i for i in range(41)]
    # the API records the 41 final states from events, a while after the burst here
    watcher.stop(until=lambda runs: sum(bool(r.state and r.state.is_final())
                                        for r in runs) == 41, timeout_s=180)
    assert watcher.error is None and watcher.flow_run_id is not None
    assert len(polls[-1]) == 41 and all(r.state.is_completed() for r in polls[-1])
    assert all(r.flow_run_id == watcher.flow_run_id for r in polls[-1])


def test_a_downstream_stage_drops_into_the_chain(sources: dict[str, Path],
                                                 tmp_path: Path) -> None:
    """How later stages join: a Stage, ``stage_task(stage)``, one entry in the chain.
    A transient error is retried; an upstream failure leaves the downstream NotReady."""
    calls: list[str] = []

    def frames_x2(ctx: StageContext) -> dict[str, Any]:
        calls.append(ctx.key)
        if len(calls) == 1:
            raise OSError("transient disk hiccup")
        frames = ctx.manifest("ingest")["summary"]["frames"]
        (ctx.out_dir / "double.json").write_text(json.dumps(2 * frames))
        return {"double": 2 * frames}

    double = stage_task(Stage(name="double", version="1", run=frames_x2, inputs=("ingest",)))

    @flow
    def two_stages(videos: list[str], store: str) -> list[dict[str, Any]]:
        chain = [for_store(t, store, retries=1) for t in (ingest, double)]
        runs = [submit_chain(chain, v, EngineConfig(), store) for v in videos]
        return [episode_row(v, futures) for v, futures in zip(videos, runs, strict=True)]

    good = copy(sources["mustard"], tmp_path / "good")
    broken = copy(sources["mustard"], tmp_path / "broken")
    (broken / "camera.json").unlink()
    store = str(tmp_path / "store")
    ok, bad = two_stages([str(good), str(broken)], store)
    assert ok["stages"] == {"ingest": "Completed", "double": "Completed"} and len(calls) == 2
    manifest = ArtifactStore(store).lookup("double", ok["keys"]["double"])
    assert manifest is not None and manifest["summary"] == {"double": 2 * 172}
    assert manifest["inputs"] == {"ingest": ok["keys"]["ingest"]}
    assert bad["status"] == "failed" and bad["stages"]["double"] == "NotReady"
    assert bad["error"].startswith("ingest: EpisodeError") and "camera.json" in bad["error"]
    ok, _ = two_stages([str(good), str(broken)], store)
    assert ok["status"] == "cached" and len(calls) == 2


def test_permanent_errors_are_not_retried_transient_ones_are(tmp_path: Path) -> None:
    """Real Prefect task runs with two retries: an EgoEngineError marked permanent fails at
    once (one call), a TransientError and an unknown exception are retried until they pass."""
    from engine.errors import EgoEngineError, TransientError
    from engine.sim import SceneError

    calls: dict[str, int] = {}

    def failing(name: str, errors: list[Exception]) -> Stage:
        def run(ctx: StageContext) -> dict[str, Any]:
            calls[name] = calls.get(name, 0) + 1
            if calls[name] <= len(errors):
                raise errors[calls[name] - 1]
            return {"calls": calls[name]}
        return Stage(name=name, version="1", run=run, inputs=("episode",))

    hiccup = EgoEngineError("a store whose lock timed out")
    hiccup.permanent = False  # the raiser knows better than the class
    stages = {"scene": failing("scene", [SceneError("bad scene")]),
              "transient": failing("transient", [TransientError("GPU went away"), hiccup]),
              "unknown": failing("unknown", [OSError("disk hiccup")])}
    src = tmp_path / "src"
    src.mkdir()
    (src / "x.txt").write_text("x")
    store = str(tmp_path / "store")

    @flow
    def run_all() -> dict[str, str]:
        out = {}
        for name, stage in stages.items():
            t = for_store(stage_task(stage), store, retries=2)
            state = t({"episode": str(src)}, EngineConfig(), store, return_state=True)
            out[name] = state.type.value
        return out

    assert run_all() == {"scene": "FAILED", "transient": "COMPLETED", "unknown": "COMPLETED"}
    assert calls == {"scene": 1, "transient": 3, "unknown": 2}


def test_engine_and_cli_import_without_prefect() -> None:
    """engine, the CLI package and every module of it import neither Prefect nor flows /
    tasks; building the parser imports the convert plug-in (flows.cli), still no Prefect."""
    code = ("import importlib, pkgutil, sys, engine.cli, engine.pipeline, engine.store.artifacts\n"
            "names = [m.name for m in pkgutil.iter_modules(engine.cli.__path__, 'engine.cli.')]\n"
            "for name in names: importlib.import_module(name)\n"
            "def loaded(*top): return sorted(m for m in sys.modules if m.split('.')[0] in top)\n"
            "print(' '.join(sorted(names)))\n"
            "print(loaded('prefect', 'flows', 'tasks'))\n"
            "parser = engine.cli.build_parser()\n"
            "print(loaded('prefect', 'tasks'), 'convert' in parser.format_help())")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    names, before, after = r.stdout.strip().splitlines()
    assert {f"engine.cli.{m}" for m in ("__main__", "config", "episode", "report", "stages",
                                        "store")} <= set(names.split())
    assert before == "[]"
    assert after == "[] True"


def test_kill9_mid_conversion_then_resume(sources: dict[str, Path], tmp_path: Path) -> None:
    """A real ``egoengine convert`` process killed with SIGKILL while solve runs (after
    its first committed chunk): nothing committed is lost or half-written; the re-run finds
    ingest/twin/retarget Cached and runs only solve, from its last committed chunk."""
    import os
    import signal
    import time

    ep = copy(sources["mustard"], tmp_path / "ep")
    store = tmp_path / "store"
    # MPC over 9 chunks, so that solve is still running when the kill lands (the poll
    # below runs every 20 ms); small, since the resumed run solves the chunks left to do
    slow = ["solve.mode=mpc", "solve.mpc.samples=8", "solve.mpc.iterations=2",
            "solve.mpc.early_stop_improvement=0.0", "solve.preview=false",
            "retarget.overlay_video=false"]
    cmd = [sys.executable, "-m", "engine.cli", "convert", str(ep), "--store", str(store),
           "--retries", "0", "--json", *slow]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    solve_dir = store / "artifacts" / "solve"
    deadline = time.monotonic() + 600
    try:
        while not list(solve_dir.glob(".work-*/chunks.npz")):  # a chunk is committed
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "solve never committed a chunk"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and Prefect's temporary server
        proc.wait()
    artifacts = ArtifactStore(store)
    committed = {s: [p.name for p in (store / "artifacts" / s).iterdir()
                     if not p.name.startswith(".")] for s in ("ingest", "twin", "retarget")}
    assert all(len(v) == 1 for v in committed.values()), committed
    for stage, (key,) in committed.items():
        assert artifacts.lookup(stage, key) is not None  # complete, manifest-last
    assert not [p for p in solve_dir.glob("*") if not p.name.startswith(".")]  # nothing half-done

    state, rows = run([ep], store, *slow)
    assert rows["ep"]["stages"] == {**all_("Cached"), "solve": "Completed",
                                    "render": "Completed", "commit": "Completed"}
    assert {s: [rows["ep"]["keys"][s]] for s in committed} == committed
    summary = artifacts.lookup("solve", rows["ep"]["keys"]["solve"])["summary"]
    assert summary["resumed_at"] >= 20  # the committed chunks were not solved again
    assert not list(solve_dir.glob(".work-*"))  # the checkpoint is gone once committed


def test_convert_on_a_dask_cluster(sources: dict[str, Path], tmp_path: Path) -> None:
    """The Dask task-runner option: the same chain on two local Dask worker processes."""
    from flows.convert import with_dask

    a, b = copy(sources["mustard"], tmp_path / "a"), copy(sources["hammer"], tmp_path / "b")
    store = tmp_path / "store"
    params = ConvertParams(videos=[str(a), str(b)], store=str(store), overrides=list(FAST),
                           retries=0)
    state = with_dask(2)(params, return_state=True)
    rows = {Path(r["path"]).name: r for r in state.result(raise_on_failure=False)}
    assert state.is_completed()
    assert [rows[n]["status"] for n in "ab"] == ["ok", "ok"]
    assert rows["a"]["stages"] == all_("Completed")
    # a re-run on threads finds everything the Dask workers wrote
    state, rows = run([a, b], store)
    assert all(r["stages"] == all_("Cached") for r in rows.values())
