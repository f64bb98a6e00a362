"""The artifact store and the Stage abstraction (engine only, no Prefect): commit protocol
(manifest last, one rename), crashes leave nothing, concurrent identical keys, cache keys."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from engine.config import EngineConfig, SynthConfig
from engine.pipeline import Stage, StageContext, StageInputError, run_stage, stage_cache_key
from engine.store.artifacts import MANIFEST, ArtifactStore
from engine.store.hashing import hash_file, hash_tree

KEY = "ab" * 32
OTHER_KEY = "cd" * 32
META: dict[str, Any] = {"stage_version": "1", "inputs": {"x": "00" * 32}, "config_hash": "ff"}


def test_commit_writes_files_then_manifest(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    assert store.lookup("demo", KEY) is None
    with store.open_dir("demo", KEY, **META) as out:
        (out.path / "sub").mkdir()
        (out.path / "sub" / "a.bin").write_bytes(b"\x00\x01")
        (out.path / "b.json").write_text("{}")
        out.summary = {"frames": 3}
        assert not store.path("demo", KEY).exists()  # invisible until committed
    folder = store.path("demo", KEY)
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest == out.manifest == store.lookup("demo", KEY)
    assert manifest["files"] == {"b.json": hash_file(folder / "b.json"),
                                 "sub/a.bin": hash_file(folder / "sub" / "a.bin")}
    assert manifest["summary"] == {"frames": 3} and manifest["stage"] == "demo"
    assert set(manifest) == {"stage", "key", "stage_version", "inputs", "config_hash", "files",
                             "summary", "created_at"}
    manifest_ns = (folder / MANIFEST).stat().st_mtime_ns
    assert all((folder / rel).stat().st_mtime_ns <= manifest_ns for rel in manifest["files"])
    assert [p.name for p in folder.parent.iterdir()] == [KEY]  # no temp folder left


def test_exception_leaves_nothing(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    with pytest.raises(RuntimeError, match="boom"):
        with store.open_dir("demo", KEY, **META) as out:
            (out.path / "half.bin").write_bytes(b"x" * 100)
            raise RuntimeError("boom")
    assert store.lookup("demo", KEY) is None
    assert list((tmp_path / "artifacts" / "demo").iterdir()) == []


def test_concurrent_identical_keys_first_complete_wins(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    with store.open_dir("demo", KEY, **META) as slow:
        (slow.path / "f.txt").write_text("slow")
        with store.open_dir("demo", KEY, **META) as fast:
            (fast.path / "f.txt").write_text("fast")
        assert store.lookup("demo", KEY) == fast.manifest
    assert slow.manifest == fast.manifest  # the loser gets the winner's manifest
    assert (store.path("demo", KEY) / "f.txt").read_text() == "fast"
    assert [p.name for p in store.path("demo", KEY).parent.iterdir()] == [KEY]


def test_lookup_ignores_damaged_folders_and_clean_removes_temp(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    store.path("demo", KEY).mkdir(parents=True)  # a folder without a manifest
    (store.path("demo", KEY) / "stray.bin").write_bytes(b"?")
    assert store.lookup("demo", KEY) is None
    with store.open_dir("demo", KEY, **META) as out:  # replaces it
        (out.path / "f.txt").write_text("ok")
    assert store.lookup("demo", KEY) is not None
    assert not (store.path("demo", KEY) / "stray.bin").exists()
    (tmp_path / "artifacts" / "demo" / ".tmp-0123-killed").mkdir()
    removed = store.clean(grace_s=0)
    assert sorted(p.name.split("-")[1] for p in removed) == ["0123", "abababababababab"]
    assert [p.name for p in store.path("demo", KEY).parent.iterdir()] == [KEY]


def test_names_are_checked(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    with pytest.raises(ValueError, match="stage name"):
        store.path("../x", KEY)
    with pytest.raises(ValueError, match="64 lowercase hex"):
        store.path("demo", "../../etc")


# ------------------------------------------------------------------------------ stages
def _copy_stage(ctx: StageContext) -> dict[str, Any]:
    text = (ctx.input_dir("src") / "data.txt").read_text()
    (ctx.out_dir / "copy.txt").write_text(text)
    return {"chars": len(text), "width": ctx.config.width}  # type: ignore[union-attr]


COPY = Stage(name="copy", version="1", run=_copy_stage, config_section="synth",
             inputs=("src",))


def _source(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "data.txt").write_text(text)
    return folder


def test_run_stage_caches_by_content_config_and_version(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path / "store")
    cfg = EngineConfig()
    src = _source(tmp_path / "a", "hello")
    manifest, cached = run_stage(COPY, {"src": src}, cfg, store)
    assert not cached and manifest["summary"] == {"chars": 5, "width": 640}
    assert manifest["inputs"] == {"src": hash_tree(src)}
    assert run_stage(COPY, {"src": src}, cfg, store) == (manifest, True)
    moved = _source(tmp_path / "elsewhere", "hello")  # same bytes, other path
    assert run_stage(COPY, {"src": moved}, cfg, store) == (manifest, True)
    key = manifest["key"]
    assert stage_cache_key(COPY, {"src": _source(src, "hellO")}, cfg)[0] != key
    narrow = EngineConfig(synth=SynthConfig(width=320))
    assert stage_cache_key(COPY, {"src": moved}, narrow)[0] != key
    bumped = Stage(name="copy", version="2", run=_copy_stage, config_section="synth",
                   inputs=("src",))
    assert stage_cache_key(bumped, {"src": moved}, cfg)[0] != key
    # a downstream input is keyed by its upstream manifest's key
    down = Stage(name="down", version="1", run=lambda ctx: {}, inputs=("copy",))
    assert stage_cache_key(down, {"copy": manifest}, cfg)[1] == {"copy": key}


def test_a_crash_inside_a_stage_leaves_nothing(tmp_path: Path) -> None:
    def crash(ctx: StageContext) -> dict[str, Any]:
        (ctx.out_dir / "partial.bin").write_bytes(b"x" * 1000)
        raise RuntimeError("solver diverged")

    store = ArtifactStore(tmp_path / "store")
    stage = Stage(name="crashy", version="1", run=crash, inputs=("src",))
    with pytest.raises(RuntimeError, match="solver diverged"):
        run_stage(stage, {"src": _source(tmp_path / "a", "x")}, EngineConfig(), store)
    assert list((tmp_path / "store" / "artifacts" / "crashy").iterdir()) == []


def test_bad_inputs_are_stage_input_errors(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    with pytest.raises(StageInputError, match="does not exist"):
        run_stage(COPY, {"src": tmp_path / "missing"}, EngineConfig(), store)
    with pytest.raises(StageInputError, match="missing \\['src'\\]"):
        run_stage(COPY, {"other": tmp_path}, EngineConfig(), store)
    with pytest.raises(ValueError, match="not a section"):
        Stage(name="x", version="1", run=_copy_stage, config_section="solver")
