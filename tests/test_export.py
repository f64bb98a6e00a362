"""The exports (engine/export, `egoengine export`, flows/export.py) on a store made by the
convert flow: LeRobot v3.0 read back with pyarrow and PyAV, the Diffusion Policy zarr with
zarr format 2, the output protocol, the CLI's errors, the flow's cache."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")

from engine.export import ExportError, export_diffusion_policy, export_lerobot  # noqa: E402
from engine.export.lerobot import CAMERA_KEY  # noqa: E402
from engine.export.video import H264Writer  # noqa: E402
from engine.store.store import DatasetStore  # noqa: E402


def _store_arrays(store: Path) -> tuple[list, dict[str, np.ndarray]]:
    ds = DatasetStore(store, read_only=True)
    readers = [ds.open_episode(e.id) for e in ds.episodes()]
    arrays = {k: np.concatenate([np.asarray(getattr(r, k)[...]) for r in readers])
              for k in ("rgb", "proprio", "action")}
    return readers, arrays


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def _decode(path: Path) -> tuple[np.ndarray, list[float]]:
    with av.open(str(path)) as c:
        frames, times = [], []
        for f in c.decode(video=0):
            frames.append(f.to_ndarray(format="rgb24"))
            times.append(float(f.pts * f.time_base))
    return np.stack(frames), times


@pytest.fixture(scope="module")
def lerobot_export(convert_flow_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "dataset"
    export_lerobot(convert_flow_store, out, repo_id="egoengine/test")
    return out


def test_lerobot_round_trip(convert_flow_store: Path, lerobot_export: Path) -> None:
    """info.json, data / episodes / tasks parquet and stats equal the store's; the MP4 has
    every frame at its timestamp, close to the store's rgb."""
    readers, arrays = _store_arrays(convert_flow_store)
    n = [r.frames for r in readers]
    total, first = sum(n), readers[0]
    info = json.loads((lerobot_export / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["robot_type"] == first.robot_type and first.robot_type
    assert info["fps"] == pytest.approx(first.fps) and isinstance(info["fps"], int)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == \
        (len(readers), total, len({r.task for r in readers}))
    assert info["splits"] == {"train": f"0:{len(readers)}"}
    assert {"chunks_size", "data_files_size_in_mb", "video_files_size_in_mb"} <= set(info)
    feats = info["features"]
    assert feats["observation.state"] == {"dtype": "float32", "shape": [arrays["proprio"].shape[1]],
                                          "names": first.proprio_names}
    assert feats["action"]["names"] == first.action_names and first.action_names
    h, w = first.rgb.shape[1:3]
    assert feats[CAMERA_KEY]["dtype"] == "video" and feats[CAMERA_KEY]["shape"] == [h, w, 3]
    assert feats[CAMERA_KEY]["info"]["video.codec"] == "h264"
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert feats[k]["shape"] == [1]

    # every file LeRobot's loader opens, from the templates and the episodes' rows
    episodes = pq.read_table(lerobot_export / "meta/episodes/chunk-000/file-000.parquet")
    rows = episodes.to_pylist()
    for row in rows:
        for rel in (info["data_path"].format(chunk_index=row["data/chunk_index"],
                                             file_index=row["data/file_index"]),
                    info["video_path"].format(video_key=CAMERA_KEY,
                                              chunk_index=row[f"videos/{CAMERA_KEY}/chunk_index"],
                                              file_index=row[f"videos/{CAMERA_KEY}/file_index"]),
                    "meta/episodes/chunk-{:03d}/file-{:03d}.parquet".format(
                        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"])):
            assert (lerobot_export / rel).is_file(), rel
    assert (lerobot_export / "meta/stats.json").is_file()

    tasks = pq.read_table(lerobot_export / "meta/tasks.parquet").to_pylist()
    task_index = {t["task"]: t["task_index"] for t in tasks}
    starts = np.cumsum([0, *n])
    assert [r["episode_index"] for r in rows] == list(range(len(readers)))
    assert [r["length"] for r in rows] == n
    assert [r["dataset_from_index"] for r in rows] == list(starts[:-1])
    assert [r["dataset_to_index"] for r in rows] == list(starts[1:])
    assert [r["tasks"] for r in rows] == [[r.task] for r in readers]
    assert [r["egoengine/episode_id"] for r in rows] == [r.id for r in readers]
    for row, s in zip(rows, starts[:-1], strict=False):
        assert row[f"videos/{CAMERA_KEY}/from_timestamp"] == pytest.approx(s / first.fps)
        assert row[f"videos/{CAMERA_KEY}/to_timestamp"] == pytest.approx(
            (s + row["length"]) / first.fps)

    data = pq.read_table(lerobot_export / "data/chunk-000/file-000.parquet")
    assert data.num_rows == total
    schema = {f.name: f.type for f in data.schema}
    assert schema["observation.state"] == pa.list_(pa.float32(), arrays["proprio"].shape[1])
    assert schema["action"] == pa.list_(pa.float32(), arrays["action"].shape[1])
    assert schema["timestamp"] == pa.float32()
    for k in ("frame_index", "episode_index", "index", "task_index"):
        assert schema[k] == pa.int64(), k
    state = np.asarray(data["observation.state"].to_pylist(), dtype=np.float32)
    np.testing.assert_array_equal(state, arrays["proprio"])
    np.testing.assert_array_equal(np.asarray(data["action"].to_pylist(), np.float32),
                                  arrays["action"])
    frame_index = np.concatenate([np.arange(k) for k in n])
    np.testing.assert_array_equal(data["frame_index"].to_numpy(), frame_index)
    np.testing.assert_array_equal(data["episode_index"].to_numpy(),
                                  np.repeat(np.arange(len(n)), n))
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(total))
    np.testing.assert_allclose(data["timestamp"].to_numpy(), frame_index / first.fps, atol=1e-6)
    np.testing.assert_array_equal(data["task_index"].to_numpy(),
                                  np.repeat([task_index[r.task] for r in readers], n))

    stats = json.loads((lerobot_export / "meta/stats.json").read_text())
    np.testing.assert_allclose(stats["observation.state"]["mean"],
                               arrays["proprio"].astype(np.float64).mean(axis=0), atol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"],
                               arrays["action"].astype(np.float64).std(axis=0), atol=1e-5)
    assert stats["observation.state"]["count"] == [total]
    image = stats[CAMERA_KEY]
    assert np.asarray(image["mean"]).shape == (3, 1, 1)
    np.testing.assert_allclose(np.asarray(image["mean"]).reshape(3),
                               arrays["rgb"].reshape(-1, 3).mean(axis=0) / 255.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(image["max"]).reshape(3),
                               arrays["rgb"].reshape(-1, 3).max(axis=0) / 255.0)

    video = lerobot_export / info["video_path"].format(video_key=CAMERA_KEY, chunk_index=0,
                                                       file_index=0)
    with av.open(str(video)) as c:
        ctx = c.streams.video[0].codec_context
        assert (ctx.name, ctx.pix_fmt) == ("h264", "yuv420p")
    frames, times = _decode(video)
    assert frames.shape == arrays["rgb"].shape
    # the frame of data row i is the one at from_timestamp + timestamp
    want = [rows[e][f"videos/{CAMERA_KEY}/from_timestamp"] + t for e, t in
            zip(data["episode_index"].to_numpy(), data["timestamp"].to_numpy(), strict=True)]
    np.testing.assert_allclose(times, want, atol=1e-4)
    assert _psnr(frames, arrays["rgb"]) > 30.0
    for s in starts[:-1]:  # each episode's first frame is its own, not a neighbour's
        assert _psnr(frames[s], arrays["rgb"][s]) > 28.0


def test_diffusion_policy_round_trip(convert_flow_store: Path, tmp_path: Path) -> None:
    """A zarr format 2 replay buffer: episode_ends cumulative, arrays equal the store's."""
    import zarr

    readers, arrays = _store_arrays(convert_flow_store)
    out = tmp_path / "replay.zarr"
    summary = export_diffusion_policy(convert_flow_store, out)
    assert summary["frames"] == arrays["rgb"].shape[0]
    assert json.loads((out / "data/img/.zarray").read_text())["zarr_format"] == 2
    root = zarr.open_group(str(out), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][...]
    assert ends.dtype == np.int64
    np.testing.assert_array_equal(ends, np.cumsum([r.frames for r in readers]))
    img = root["data/img"]
    assert img.dtype == np.uint8 and img.shape == arrays["rgb"].shape
    np.testing.assert_array_equal(img[...], arrays["rgb"])
    np.testing.assert_array_equal(root["data/state"][...], arrays["proprio"])
    np.testing.assert_array_equal(root["data/action"][...], arrays["action"])
    poses = np.concatenate([np.asarray(r.object_poses[...]) for r in readers])
    np.testing.assert_array_equal(root["data/object_poses"][...], poses)
    attrs = root.attrs["egoengine"]
    assert attrs["state_names"] == readers[0].proprio_names
    assert attrs["action_names"] == readers[0].action_names
    assert attrs["episode_ids"] == [r.id for r in readers]
    assert set(attrs["keys"]) == {"img", "state", "action", "object_poses"}


def test_output_is_refused_kept_or_replaced_whole(convert_flow_store: Path,
                                                  tmp_path: Path) -> None:
    """A non-empty output is refused and left alone; a failed export leaves nothing; with
    overwrite the old output is replaced only by a complete one. Episode order is the one
    given."""
    out = tmp_path / "replay.zarr"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not empty"):
        export_diffusion_policy(convert_flow_store, out)
    assert (out / "keep.txt").read_text() == "mine"
    with pytest.raises(ExportError, match="no committed episode 'nope'"):
        export_diffusion_policy(convert_flow_store, out, episodes=["nope"], overwrite=True)
    assert (out / "keep.txt").read_text() == "mine"
    assert [p.name for p in tmp_path.iterdir()] == ["replay.zarr"]  # no partial left
    ids = [e.id for e in DatasetStore(convert_flow_store, read_only=True).episodes()]
    export_diffusion_policy(convert_flow_store, out, episodes=ids[::-1], overwrite=True)
    assert not (out / "keep.txt").exists()
    assert json.loads((out / ".zattrs").read_text())["egoengine"]["episode_ids"] == ids[::-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.zarr"]


def test_episodes_that_do_not_fit_one_dataset(tmp_path: Path) -> None:
    """Episodes of different fps cannot share one dataset: one clear error."""
    store = DatasetStore(tmp_path / "store", create=True)
    for name, fps in (("a", 30.0), ("b", 15.0)):
        store.write_episode(name, rgb=np.zeros((3, 4, 6, 3), np.uint8),
                            proprio=np.zeros((3, 2), np.float32),
                            action=np.zeros((3, 2), np.float32),
                            object_poses=np.tile(np.eye(4), (3, 1, 1, 1)), object_names=["o"],
                            fps=fps, source="s", task="t", metrics={}, provenance={})
    with pytest.raises(ExportError, match=r"episode 'b' does not fit .* fps 15"):
        export_lerobot(tmp_path / "store", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    summary = export_lerobot(tmp_path / "store", tmp_path / "out", episodes=["b"])
    assert summary["frames"] == 3
    info = json.loads((tmp_path / "out/meta/info.json").read_text())
    assert info["features"]["observation.state"]["names"] == ["proprio_0", "proprio_1"]
    assert info["robot_type"] is None


def test_h264_writer_pads_odd_sizes(tmp_path: Path) -> None:
    """yuv420p needs even sizes: odd frames are padded by their edge, not cropped."""
    rng = np.random.default_rng(0)
    frames = np.repeat(np.repeat(rng.integers(0, 256, (5, 5, 4, 3), np.uint8), 8, 1), 8, 2)
    frames = frames[:, :39, :31]  # 39 x 31
    with H264Writer(tmp_path / "v.mp4", 10.0, 39, 31) as vw:
        vw.write(frames)
    decoded, times = _decode(tmp_path / "v.mp4")
    assert decoded.shape == (5, 40, 32, 3)
    np.testing.assert_allclose(times, np.arange(5) / 10.0, atol=1e-6)
    assert _psnr(decoded[:, :39, :31], frames) > 30.0


def test_cli_export(convert_flow_store: Path, tmp_path: Path,
                    capsys: pytest.CaptureFixture[str]) -> None:
    """`egoengine export`: one error line and exit 1 for a bad store, an unknown episode or
    an existing output; a good run prints the summary and its progress on stderr."""
    from engine.cli import main

    cases = [
        (["export", "lerobot", str(tmp_path / "missing"), "--out", str(tmp_path / "a")],
         "no such dataset store"),
        (["export", "diffusion-policy", str(convert_flow_store), "--out",
          str(tmp_path / "b.zarr"), "--episodes", "nope"], "no committed episode 'nope'"),
        (["export", "lerobot", str(convert_flow_store), "--out", str(tmp_path),
          "--repo-id", "x"], "exists and is not empty"),
        (["export", "lerobot", str(convert_flow_store), "--out", str(tmp_path / "c"),
          "--repo-id", "bad name!"], "repo_id"),
    ]
    (tmp_path / "occupied").write_text("x")
    for argv, message in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and err[0].startswith(
            f"egoengine export {argv[1]}: error:"), err
    assert not (tmp_path / "c").exists() and not (tmp_path / "b.zarr").exists()
    ids = [e.id for e in DatasetStore(convert_flow_store, read_only=True).episodes()]
    out = tmp_path / "one.zarr"
    assert main(["export", "diffusion-policy", str(convert_flow_store), "--out", str(out),
                 "--episodes", ids[0], "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["episodes"] == 1
    assert "[diffusion-policy]" in captured.err


def test_export_flow_runs_once_then_is_cached(convert_flow_store: Path,
                                              tmp_path: Path) -> None:
    """The export flow writes the export; the same parameters again are Cached and write
    nothing; a deleted output is exported again."""
    from flows.export import ExportParams, export

    work = tmp_path / "work"
    params = ExportParams(store=str(convert_flow_store), format="lerobot",
                          out=str(tmp_path / "ds"), work=str(work))
    first = export(params)
    assert first["status"] == "ok" and first["episodes"] >= 1
    info = tmp_path / "ds/meta/info.json"
    stamp = info.stat().st_mtime_ns
    second = export(params)
    assert second["status"] == "cached" and second["key"] == first["key"]
    assert info.stat().st_mtime_ns == stamp
    import shutil

    shutil.rmtree(tmp_path / "ds")
    third = export(params)
    assert third["status"] == "ok" and info.is_file()
