"""The dataset store (engine/store): round trip, input checks, the commit protocol (crash
before commit, re-commit, gc), concurrent writer processes, FrameIndex / torch Dataset,
content hashing and cache keys, and the ``egoengine store`` CLI."""

from __future__ import annotations

import json
import multiprocessing as mp
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from engine.store import hashing
from engine.store.frame_index import FrameIndex
from engine.store.store import DatasetStore, EpisodeNotFoundError, StoreError

REPO = Path(__file__).resolve().parents[1]
T, H, W, D, A = 5, 12, 16, 7, 6
OBJECTS = ["bottle", "plate"]


def make_episode(seed: int, frames: int = T, mask: bool = True) -> dict[str, Any]:
    """Keyword arguments of ``write_episode``, deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (frames, len(OBJECTS), 1, 1))
    poses[:, :, :3, 3] = rng.normal(size=(frames, len(OBJECTS), 3))
    kwargs: dict[str, Any] = dict(
        rgb=rng.integers(0, 256, (frames, H, W, 3), dtype=np.uint8),
        proprio=rng.normal(size=(frames, D)).astype(np.float32),
        action=rng.normal(size=(frames, A)).astype(np.float32),
        object_poses=poses, object_names=OBJECTS, fps=30.0, source="synthetic",
        task="mustard", metrics={"success": bool(seed % 2), "seed": seed},
        provenance={"inputs": {"episode": "ab" * 32}, "code_version": "test"})
    if mask:
        kwargs["robot_visible_mask"] = rng.random((frames, H, W)) > 0.5
    return kwargs


@pytest.fixture
def store(tmp_path: Path) -> DatasetStore:
    return DatasetStore(tmp_path / "store", create=True)


def attempt_dirs(store: DatasetStore) -> list[str]:
    """``"<episode>/<attempt>"`` of every attempt in the store (a folder or a bucket)."""
    files = store._files
    return sorted(f"{e}/{a}" for e in files.list_names("attempts")
                  for a in files.list_names(f"attempts/{e}") if a != "zarr.json")


# ------------------------------------------------------------------------ round trip
def test_round_trip(store: DatasetStore) -> None:
    ep = make_episode(1)
    attempt = store.write_episode("ep_1", **ep)
    [info] = store.episodes()
    assert (info.id, info.source, info.task, info.frames, info.fps, info.attempt) == (
        "ep_1", "synthetic", "mustard", T, 30.0, attempt)
    assert info.sr == 1.0 and info.metrics == {"success": True, "seed": 1}
    assert store.has_episode("ep_1") and not store.has_episode("other")

    r = store.open_episode("ep_1")
    assert len(r) == T and r.attempt == attempt and r.committed_at == info.committed_at
    np.testing.assert_array_equal(r.rgb[2], ep["rgb"][2])
    np.testing.assert_array_equal(r.rgb[...], ep["rgb"])
    np.testing.assert_array_equal(r.proprio[...], ep["proprio"])
    np.testing.assert_array_equal(r.action[...], ep["action"])
    np.testing.assert_array_equal(r.object_poses[...], ep["object_poses"])
    assert r.robot_visible_mask is not None
    np.testing.assert_array_equal(r.robot_visible_mask[...], ep["robot_visible_mask"])
    assert (r.rgb.dtype, r.proprio.dtype, r.action.dtype, r.object_poses.dtype) == (
        np.uint8, np.float32, np.float32, np.float64)
    assert r.rgb.chunks == (1, H, W, 3)
    assert r.object_names == OBJECTS and r.metrics == ep["metrics"]
    assert r.provenance == ep["provenance"]
    assert r.attrs["complete"] is True and r.attrs["frames"] == T
    assert {"engine_version", "zarr_version", "pid"} <= set(r.attrs["writer"])
    # written without robot_type / names (as every episode before them): not stored, None
    assert not {"robot_type", "proprio_names", "action_names"} & set(r.attrs)
    assert (r.robot_type, r.proprio_names, r.action_names) == (None, None, None)
    assert (info.robot_type, info.proprio_names, info.action_names) == (None, None, None)

    record = json.loads((store.root / "commits" / "ep_1.json").read_text())
    assert record["attempt"] == attempt and record["frames"] == T
    assert record["summary"]["sr"] == 1.0
    info_dict = store.info()
    assert info_dict["format"] == "egoengine-store" and info_dict["version"] == 1
    assert info_dict["num_episodes"] == 1 and info_dict["num_frames"] == T
    assert info_dict["episodes"][0]["id"] == "ep_1"
    assert info_dict["episodes"][0]["robot_type"] is None
    assert info_dict["episodes"][0]["proprio_names"] is None
    # no consolidated metadata anywhere
    assert "consolidated_metadata" not in (store.root / "zarr.json").read_text()


def test_optional_mask_absent_and_float64_inputs_cast(store: DatasetStore) -> None:
    ep = make_episode(2, mask=False)
    ep["proprio"] = ep["proprio"].astype(np.float64)
    store.write_episode("ep_2", **ep)
    r = store.open_episode("ep_2")
    assert r.robot_visible_mask is None and r.proprio.dtype == np.float32


PROPRIO_NAMES = [f"joint_{i}" for i in range(D)]
ACTION_NAMES = [f"target_{i}" for i in range(A)]
ROBOT = dict(robot_type="shadow_dexee", proprio_names=PROPRIO_NAMES, action_names=ACTION_NAMES)


def test_robot_type_and_column_names_round_trip(store: DatasetStore) -> None:
    store.write_episode("ep_r", **make_episode(1), robot_type="shadow_dexee",
                        proprio_names=tuple(PROPRIO_NAMES), action_names=ACTION_NAMES)
    [info] = store.episodes()
    assert (info.robot_type, info.proprio_names, info.action_names) == (
        "shadow_dexee", PROPRIO_NAMES, ACTION_NAMES)
    r = store.open_episode("ep_r")
    assert (r.robot_type, r.proprio_names, r.action_names) == (
        "shadow_dexee", PROPRIO_NAMES, ACTION_NAMES)
    assert r.attrs["proprio_names"] == PROPRIO_NAMES  # stored as a list in the group attrs
    [row] = store.info()["episodes"]
    assert (row["robot_type"], row["proprio_names"], row["action_names"]) == (
        "shadow_dexee", PROPRIO_NAMES, ACTION_NAMES)
    assert json.loads(json.dumps(row)) == row
    # given alone, the others stay absent
    store.write_episode("ep_s", **make_episode(2), robot_type="panda")
    r = store.open_episode("ep_s")
    assert (r.robot_type, r.proprio_names, r.action_names) == ("panda", None, None)


def test_same_inputs_give_the_same_bytes(store: DatasetStore) -> None:
    """Two writes of one episode: every array file and array metadata document is
    byte-identical, the group attrs differ only in the attempt id, writer and clocks."""
    first = store.write_episode("ep_d", **make_episode(3), **ROBOT)
    second = store.write_episode("ep_d", **make_episode(3), **ROBOT)
    a, b = (store.root / "attempts" / "ep_d" / x for x in (first, second))
    files = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    assert files == sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
    assert "obs/rgb/c/0/0/0/0" in files and "obs/proprio/zarr.json" in files
    for rel in files:
        if rel != "zarr.json":
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    volatile = {"attempt", "writer", "created_at", "created_unix", "completed_at"}
    attrs_a, attrs_b = (
        {k: v for k, v in json.loads((x / "zarr.json").read_text())["attributes"].items()
         if k not in volatile} for x in (a, b))
    assert attrs_a == attrs_b and attrs_a["action_names"] == ACTION_NAMES


def test_store_root_checks(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="does not exist"):
        DatasetStore(tmp_path / "missing")
    (tmp_path / "plain").mkdir()
    with pytest.raises(StoreError, match=r"plain: not a dataset store \(no store.json\)"):
        DatasetStore(tmp_path / "plain")
    (tmp_path / "plain" / "x.txt").write_text("x")
    with pytest.raises(StoreError, match="not empty"):
        DatasetStore(tmp_path / "plain", create=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="file: is a file"):
        DatasetStore(tmp_path / "file", create=True)
    root = tmp_path / "s"
    DatasetStore(root, create=True)
    assert json.loads((root / "store.json").read_text()) == {
        "format": "egoengine-store", "version": 1}
    DatasetStore(root, create=True)  # opening again is fine
    (root / "store.json").write_text('{"format": "egoengine-store", "version": 99}')
    with pytest.raises(StoreError, match="version 99"):
        DatasetStore(root)


# ------------------------------------------------------------------------ bad inputs
@pytest.mark.parametrize("change, name", [
    (lambda e: e.update(proprio=e["proprio"][:-1]), "proprio"),
    (lambda e: e.update(action=e["action"][:-1]), "action"),
    (lambda e: e.update(object_poses=e["object_poses"][:-1]), "object_poses"),
    (lambda e: e.update(robot_visible_mask=e["robot_visible_mask"][:-1]), "robot_visible_mask"),
    (lambda e: e.update(rgb=e["rgb"].astype(np.float32)), "rgb"),
    (lambda e: e.update(rgb=e["rgb"][0]), "rgb"),
    (lambda e: e.update(rgb=e["rgb"][..., :2]), "rgb"),
    (lambda e: e.update(proprio=e["proprio"][:, 0]), "proprio"),
    (lambda e: e.update(action=e["action"].astype(np.int32)), "action"),
    (lambda e: e["action"].__setitem__((3, 0), np.nan), "action"),
    (lambda e: e.update(object_poses=e["object_poses"][:, :, :3]), "object_poses"),
    (lambda e: e["object_poses"].__setitem__((1, 0, 0, 0), 2.0), "object_poses"),
    (lambda e: e.update(object_names=["bottle"]), "object_names"),
    (lambda e: e.update(robot_visible_mask=e["robot_visible_mask"].astype(np.uint8)),
     "robot_visible_mask"),
    (lambda e: e.update(robot_visible_mask=e["robot_visible_mask"][:, :-1]),
     "robot_visible_mask"),
    (lambda e: e.update(fps=0), "fps"),
    (lambda e: e.update(task=""), "task"),
    (lambda e: e.update(metrics={"x": object()}), "metrics"),
    (lambda e: e.update(metrics={"x": float("nan")}), "metrics"),
    (lambda e: e.update(robot_type=""), "robot_type"),
    (lambda e: e.update(robot_type=7), "robot_type"),
    (lambda e: e.update(proprio_names=PROPRIO_NAMES[:-1]), "proprio_names"),
    (lambda e: e.update(proprio_names="joint_0"), "proprio_names"),
    (lambda e: e.update(proprio_names=[*PROPRIO_NAMES[:-1], ""]), "proprio_names"),
    (lambda e: e.update(action_names=[*ACTION_NAMES, "extra"]), "action_names"),
    (lambda e: e.update(action_names=[*ACTION_NAMES[:-1], ACTION_NAMES[0]]), "action_names"),
    (lambda e: e.update(action_names=[*ACTION_NAMES[:-1], 5]), "action_names"),
])
def test_bad_inputs_name_the_argument(store: DatasetStore, change: Any, name: str) -> None:
    ep = make_episode(3)
    change(ep)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        store.write_episode("bad", **ep)
    assert store.episodes() == [] and not (store.root / "attempts").exists()
    assert not (store.root / "commits").exists()


def test_column_name_errors_give_the_numbers(store: DatasetStore) -> None:
    with pytest.raises(ValueError, match=rf"^proprio_names: {D - 1} names for {D} columns "
                                         rf"of proprio \(proprio is \[T,{D}\]\)$"):
        store.write_episode("bad", **make_episode(3), proprio_names=PROPRIO_NAMES[:-1])
    with pytest.raises(ValueError, match=rf"^action_names: {A + 1} names for {A} columns "
                                         "of action"):
        store.write_episode("bad", **make_episode(3), action_names=[*ACTION_NAMES, "x"])
    with pytest.raises(ValueError, match=r"^action_names: names must be distinct, "
                                         r"\['target_0'\] repeated"):
        store.write_episode("bad", **make_episode(3),
                            action_names=[*ACTION_NAMES[:-1], "target_0"])
    assert not (store.root / "attempts").exists()


def test_bad_episode_id(store: DatasetStore) -> None:
    for bad in ["", "../x", "a/b", ".hidden", "x" * 201]:
        with pytest.raises(ValueError, match="^episode_id"):
            store.write_episode(bad, **make_episode(0))
    with pytest.raises(EpisodeNotFoundError, match="no committed episode '../x'"):
        store.open_episode("../x")


# ------------------------------------------------------------------ commit protocol
def test_crash_before_commit_is_invisible_and_collected(store: DatasetStore,
                                                        monkeypatch: pytest.MonkeyPatch
                                                        ) -> None:
    from engine.store import store as store_mod

    ep = store_mod.validate_episode_inputs(**make_episode(4))
    store._write_attempt("ep_4", "0" * 32, ep)  # attempt written, process "dies" here
    assert store.episodes() == [] and not store.has_episode("ep_4")
    with pytest.raises(EpisodeNotFoundError):
        store.open_episode("ep_4")

    def crash(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("killed before commit")

    monkeypatch.setattr(DatasetStore, "_commit", crash)
    with pytest.raises(RuntimeError, match="killed"):
        store.write_episode("ep_4", **make_episode(4))
    monkeypatch.undo()
    assert store.episodes() == [] and len(attempt_dirs(store)) == 2
    assert store.gc() == []  # both younger than the default grace period
    before = attempt_dirs(store)
    assert sorted(store.gc(grace_s=0)) == before
    assert attempt_dirs(store) == [] and store.episodes() == []


def test_incomplete_attempt_behind_a_commit_is_hidden(store: DatasetStore) -> None:
    attempt = store.write_episode("ep_5", **make_episode(5))
    group_json = store.root / "attempts" / "ep_5" / attempt / "zarr.json"
    meta = json.loads(group_json.read_text())
    meta["attributes"]["complete"] = False  # as if the writer died mid-attempt
    group_json.write_text(json.dumps(meta))
    assert store.episodes() == [] and not store.has_episode("ep_5")
    with pytest.raises(EpisodeNotFoundError):
        store.open_attempt("ep_5", attempt)
    assert store.gc(grace_s=0) == []  # still referenced by the commit record: kept
    assert attempt_dirs(store) == [f"ep_5/{attempt}"]


def test_failed_attempt_write_cleans_up(store: DatasetStore,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import zarr

    real = zarr.Group.create_array
    calls = []

    def failing(self: Any, *args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(zarr.Group, "create_array", failing)
    with pytest.raises(OSError, match="disk full"):
        store.write_episode("ep_8", **make_episode(8))
    assert attempt_dirs(store) == [] and store.episodes() == []
    assert not (store.root / "commits").exists()


def test_recommit_replaces(store: DatasetStore) -> None:
    first = store.write_episode("ep_6", **make_episode(6))
    second_ep = make_episode(7, frames=T + 2)
    second = store.write_episode("ep_6", **second_ep)
    assert first != second
    [info] = store.episodes()
    assert info.attempt == second and info.frames == T + 2
    np.testing.assert_array_equal(store.open_episode("ep_6").rgb[...], second_ep["rgb"])
    assert store.gc(grace_s=0) == [f"ep_6/{first}"]
    assert attempt_dirs(store) == [f"ep_6/{second}"]
    assert store.open_episode("ep_6").attempt == second


# -------------------------------------------------------------------- concurrency
SHARED = "shared"


def _writer(root: str, w: int, barrier: Any, results: Any) -> None:
    """Process ``w``: 4 own episodes, plus the shared id for writers 0 and 1."""
    store = DatasetStore(root)
    barrier.wait(timeout=60)
    attempts = {}
    for j in range(4):
        eid = f"w{w}_e{j}"
        attempts[eid] = store.write_episode(eid, **make_episode(100 * w + j))
        if j == 1 and w in (0, 1):
            attempts[SHARED] = store.write_episode(SHARED, **make_episode(1000 + w))
    results.put((w, attempts))


def run_writers(root: str, timeout_s: float = 120) -> dict[int, dict[str, str]]:
    """Three :func:`_writer` processes at once on the store ``root``: {writer: attempts}."""
    ctx = mp.get_context("spawn")  # children inherit the environment (an S3 endpoint)
    barrier, results = ctx.Barrier(3), ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(root, w, barrier, results)) for w in range(3)]
    for p in procs:
        p.start()
    got = dict(results.get(timeout=timeout_s) for _ in procs)
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    return got


@pytest.mark.parametrize("where", ["folder", "s3"])
def test_concurrent_writer_processes(tmp_path: Path, where: str,
                                     request: pytest.FixtureRequest) -> None:
    """Three writer processes on one store, a folder or an S3 bucket (a local S3 server,
    tests/conftest.py): none lost, none twice, the losing write the only garbage."""
    root = (str(tmp_path / "store") if where == "folder"
            else f"{request.getfixturevalue('s3_bucket')}/writers")
    DatasetStore(root, create=True)
    got = run_writers(root, timeout_s=300)

    store = DatasetStore(root)
    infos = store.episodes()
    expected = {f"w{w}_e{j}" for w in range(3) for j in range(4)} | {SHARED}
    assert sorted(i.id for i in infos) == sorted(expected)  # no duplicates, none missing
    for info in infos:
        r = store.open_episode(info.id)
        seed = r.metrics["seed"]
        if info.id == SHARED:
            writer = seed - 1000
            assert writer in (0, 1) and info.attempt == got[writer][SHARED]
        else:
            w, j = int(info.id[1]), int(info.id[-1])
            assert seed == 100 * w + j and info.attempt == got[w][info.id]
        ep = make_episode(seed)
        np.testing.assert_array_equal(r.rgb[...], ep["rgb"])
        np.testing.assert_array_equal(r.action[...], ep["action"])
        np.testing.assert_array_equal(r.robot_visible_mask[...], ep["robot_visible_mask"])
    # the losing write of the shared id is the only garbage, and it is complete too
    loser = got[0][SHARED] if store.open_episode(SHARED).attempt == got[1][SHARED] \
        else got[1][SHARED]
    assert len(attempt_dirs(store)) == 14
    assert store.gc(grace_s=0) == [f"{SHARED}/{loser}"]
    assert len(store.episodes()) == 13


# ---------------------------------------------------------------- frame index / torch
def test_frame_index_and_torch_dataset(store: DatasetStore) -> None:
    import torch
    from torch.utils.data import DataLoader

    from engine.store.torch_dataset import StoreFrameDataset

    eps = {"a": make_episode(10, frames=3), "b": make_episode(11, frames=4)}
    for eid, ep in eps.items():
        store.write_episode(eid, **ep)
    index = FrameIndex(store)
    assert len(index) == 7
    assert [index.locate(i) for i in (0, 2, 3, 6, -1)] == [
        ("a", 0), ("a", 2), ("b", 0), ("b", 3), ("b", 3)]
    item = index[4]
    np.testing.assert_array_equal(item["rgb"], eps["b"]["rgb"][1])
    np.testing.assert_array_equal(item["proprio"], eps["b"]["proprio"][1])
    np.testing.assert_array_equal(item["action"], eps["b"]["action"][1])
    assert item["episode_index"] == 1 and item["t"] == 1
    with pytest.raises(IndexError):
        index[7]
    clone = pickle.loads(pickle.dumps(index))  # what DataLoader workers get
    np.testing.assert_array_equal(clone[4]["rgb"], item["rgb"])

    ds = StoreFrameDataset(store, horizon=3)
    assert len(ds) == 7
    last = ds[6]  # b, t=3: chunk = [a3, a3, a3] (padded with the last action)
    np.testing.assert_array_equal(last["action"].numpy(), eps["b"]["action"][[3, 3, 3]])
    assert last["action_is_pad"].tolist() == [False, True, True]
    batches = list(DataLoader(ds, batch_size=4, shuffle=False, num_workers=0))
    assert [b["rgb"].shape for b in batches] == [(4, H, W, 3), (3, H, W, 3)]
    assert batches[0]["action"].shape == (4, 3, A) and batches[0]["rgb"].dtype == torch.uint8
    np.testing.assert_array_equal(batches[0]["proprio"][3].numpy(), eps["b"]["proprio"][0])
    # the index pins the attempts it saw: a re-commit does not shift it
    store.write_episode("a", **make_episode(12, frames=5))
    np.testing.assert_array_equal(index[0]["rgb"], eps["a"]["rgb"][0])
    assert len(FrameIndex(store)) == 9


# --------------------------------------------------------------------------- hashing
def test_hash_file_is_content_only(tmp_path: Path) -> None:
    data = bytes(range(256)) * 5000  # > one 1 MiB block
    (tmp_path / "a.bin").write_bytes(data)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "other.name").write_bytes(data)
    h = hashing.hash_file(tmp_path / "a.bin")
    assert h == hashing.hash_file(tmp_path / "sub" / "other.name") == hashing.hash_bytes(data)
    changed = bytearray(data)
    changed[-1] ^= 1
    (tmp_path / "b.bin").write_bytes(changed)
    assert hashing.hash_file(tmp_path / "b.bin") != h


def test_hash_tree(tmp_path: Path) -> None:
    def make(folder: Path) -> Path:
        (folder / "objects").mkdir(parents=True)
        (folder / "episode.json").write_text('{"id": "x"}')
        (folder / "objects" / "bottle.obj").write_text("v 0 0 0\n")
        return folder

    a, b = make(tmp_path / "a"), make(tmp_path / "elsewhere" / "b")
    h = hashing.hash_tree(a)
    assert hashing.hash_tree(b) == h  # location does not count
    for extra in ["gt/meta.json", "preview/contact_sheet.png", "objects/x.obj.tmp",
                  "rgb.mp4.partial", "x.partial-123/f"]:
        (a / extra).parent.mkdir(parents=True, exist_ok=True)
        (a / extra).write_text("ignored")
    assert hashing.hash_tree(a) == h
    (a / "objects" / "gt").mkdir()  # only top-level gt/ is ignored
    (a / "objects" / "gt" / "f").write_text("counted")
    assert hashing.hash_tree(a) != h
    (b / "objects" / "bottle.obj").write_text("v 0 0 1\n")
    assert hashing.hash_tree(b) != h
    (b / "objects" / "bottle.obj").write_text("v 0 0 0\n")
    (b / "objects" / "bottle.obj").rename(b / "objects" / "bottle2.obj")
    assert hashing.hash_tree(b) != h  # renames count
    assert hashing.hash_tree(a, ignore=()) != hashing.hash_tree(a)
    with pytest.raises(NotADirectoryError):
        hashing.hash_tree(a / "episode.json")


def test_hash_json_and_stage_key() -> None:
    assert hashing.canonical_json({"b": 1, "a": [np.float32(0.5), (1, 2)]}) == \
        '{"a":[0.5,[1,2]],"b":1}'
    assert hashing.hash_json({"x": np.arange(3)}) == hashing.hash_json({"x": [0, 1, 2]})
    assert hashing.hash_json({"a": 1, "b": 2}) == hashing.hash_json({"b": 2, "a": 1})
    with pytest.raises(ValueError, match="nan"):
        hashing.hash_json({"x": float("nan")})
    with pytest.raises(TypeError):
        hashing.hash_json({"x": {1, 2}})
    from engine.config import EngineConfig, config_hash

    section = EngineConfig().synth
    assert hashing.hash_json(section) == config_hash(section)

    base = dict(stage="solve", stage_version="1", input_hashes={"retarget": "aa", "twin": "bb"},
                config={"horizon": 20})
    key = hashing.stage_key(**base)
    assert len(key) == 64 and key == hashing.stage_key(**{
        **base, "input_hashes": {"twin": "bb", "retarget": "aa"}})
    for change in [{"stage": "render"}, {"stage_version": "2"},
                   {"input_hashes": {"retarget": "aa", "twin": "bc"}},
                   {"input_hashes": {"retarget": "aa"}}, {"config": {"horizon": 21}}]:
        assert hashing.stage_key(**{**base, **change}) != key, change
    assert hashing.hash_array(np.zeros(3, np.float32)) != hashing.hash_array(np.zeros(3))


# ------------------------------------------------------------------------------- CLI
def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "engine.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_cli_store_info_and_gc(store: DatasetStore, tmp_path: Path) -> None:
    first = store.write_episode("ep_9", **make_episode(9))
    store.write_episode("ep_9", **make_episode(9), **ROBOT)
    r = run_cli("store", "info", str(store.root), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["num_episodes"] == 1 and info["num_frames"] == T
    assert info["episodes"][0]["id"] == "ep_9" and info["episodes"][0]["sr"] == 1.0
    assert info["episodes"][0]["robot_type"] == "shadow_dexee"
    assert info["episodes"][0]["action_names"] == ACTION_NAMES
    r = run_cli("store", "info", str(store.root))
    assert r.returncode == 0 and "1 episodes, 5 frames" in r.stdout and "ep_9" in r.stdout
    r = run_cli("store", "gc", str(store.root), "--grace-s", "0")
    assert r.returncode == 0 and f"deleted attempt ep_9/{first}" in r.stdout
    (tmp_path / "plain").mkdir()
    r = run_cli("store", "info", str(tmp_path / "plain"), "--json")
    assert r.returncode == 1 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "plain: not a dataset store" in lines[0]
