"""Export store episodes as a LeRobot dataset v3.0 folder (parquet + H.264 MP4 + meta).

Layout written (LeRobot's published v3.0 format; docs/formats.md "LeRobot v3 export")::

    meta/info.json                     codebase_version "v3.0", robot_type, fps, totals,
                                       chunks_size, data/video_files_size_in_mb, splits,
                                       data_path / video_path templates, features
    meta/stats.json                    per feature: min / max / mean / std / count
                                       (images: per channel, [3,1,1], pixel values / 255)
    meta/tasks.parquet                 one row per distinct task: task (index), task_index
    meta/episodes/chunk-000/file-000.parquet
                                       one row per episode: episode_index, tasks, length,
                                       dataset_from_index / dataset_to_index (global frame
                                       rows, to exclusive), data/chunk_index, data/file_index,
                                       videos/<key>/{chunk_index, file_index, from_timestamp,
                                       to_timestamp}, meta/episodes/{chunk_index,file_index},
                                       stats/<feature>/<stat>, egoengine/episode_id
    meta/egoengine.json                what was exported from which store (not read by LeRobot)
    data/chunk-000/file-000.parquet    one row per frame: observation.state, action
                                       (fixed-size float32 lists), timestamp (float32, s from
                                       the episode's start), frame_index, episode_index,
                                       index, task_index (int64)
    videos/observation.images.<camera>/chunk-000/file-000.mp4
                                       every episode's obs/rgb, concatenated in episode order

Frames: row ``index`` of the data file is frame ``frame_index`` of episode
``episode_index``; its image is the video frame at ``from_timestamp + timestamp`` seconds.
All episodes go into one data file and one video file per camera (chunk 000, file 000); the
``*_files_size_in_mb`` fields are raised to at least the written sizes.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .common import (EXPORT_VERSION, ExportError, ImageStats, Moments, ProgressFn,
                     Selection, prefetch, select_episodes, staged_output)
from .video import H264Writer, VideoOptions, even_size

__all__ = ["CAMERA_KEY", "CODEBASE_VERSION", "export_lerobot"]

CODEBASE_VERSION = "v3.0"
#: The observation video's feature key (the store has one camera: the egocentric one).
CAMERA_KEY = "observation.images.egocentric"
CHUNKS_SIZE = 1000  # LeRobot's default: files per chunk folder
DATA_FILES_SIZE_IN_MB = 100  # LeRobot's defaults (limits for writers that append)
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
_REPO_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*(/[A-Za-z0-9][A-Za-z0-9_.-]*)?")
_BLOCK_FRAMES = 64  # frames read from the store at once

_SCALARS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _features(sel: Selection, video: VideoOptions) -> dict[str, Any]:
    height, width = even_size(sel.height, sel.width)
    fps = _fps_value(sel.fps)
    return {
        "observation.state": {"dtype": "float32", "shape": [len(sel.proprio_names)],
                              "names": list(sel.proprio_names)},
        "action": {"dtype": "float32", "shape": [len(sel.action_names)],
                   "names": list(sel.action_names)},
        CAMERA_KEY: {
            "dtype": "video", "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {"video.height": height, "video.width": width, "video.codec": "h264",
                     "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                     "video.fps": fps, "video.channels": 3, "has_audio": False,
                     "video.crf": video.crf, "video.g": video.gop,
                     "video.preset": video.preset}},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _fps_value(fps: float) -> int | float:
    """info.json's ``fps``: an int when whole (LeRobot's own datasets), else the float."""
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else float(fps)


def _check_repo_id(repo_id: str | None, store_root: Any) -> str:
    if repo_id is None:
        name = Path(str(store_root)).name or "store"
        return f"egoengine/{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}"
    if not _REPO_ID_RE.fullmatch(repo_id):
        raise ExportError(f"repo_id: {repo_id!r} is not a dataset name like 'user/name' "
                          "(letters, digits, _ . -)")
    return repo_id


def _size_mb(path: Path) -> int:
    return max(1, math.ceil(path.stat().st_size / 2**20))


def export_lerobot(store: Any, out: str | os.PathLike[str], repo_id: str | None = None,
                   episodes: Sequence[str] | None = None, *, overwrite: bool = False,
                   video: VideoOptions | None = None,
                   progress: ProgressFn | None = None) -> dict[str, Any]:
    """Write the ``episodes`` of ``store`` (a :class:`DatasetStore` or its path; ``None``:
    all, sorted by id) as a LeRobot v3.0 dataset folder at ``out`` (layout: module
    docstring). ``out`` must be missing or empty unless ``overwrite``; it appears only when
    complete. ``progress(done, total, "lerobot")`` counts frames. Returns a summary (out,
    repo_id, episodes, frames, files, seconds). Raises :class:`ExportError` (bad store,
    unknown episode, output exists, episodes that do not fit one dataset)."""
    import time

    import pyarrow as pa
    import pyarrow.parquet as pq

    started = time.perf_counter()
    video = video or VideoOptions()
    sel = select_episodes(store, episodes)
    repo_id = _check_repo_id(repo_id, sel.store.root)
    tasks: list[str] = []
    readers = [sel.store.open_episode(i) for i in sel.ids]
    for r in readers:
        if r.task not in tasks:
            tasks.append(r.task)
    features = _features(sel, video)
    state_dim, action_dim = len(sel.proprio_names), len(sel.action_names)
    total = sel.total_frames
    with staged_output(out, overwrite=overwrite) as tmp:
        for sub in ("meta/episodes/chunk-000", "data/chunk-000",
                    f"videos/{CAMERA_KEY}/chunk-000"):
            (tmp / sub).mkdir(parents=True)
        video_rel = VIDEO_PATH.format(video_key=CAMERA_KEY, chunk_index=0, file_index=0)
        data_rel = DATA_PATH.format(chunk_index=0, file_index=0)
        columns: dict[str, list[np.ndarray]] = {k: [] for k in
                                                ("observation.state", "action", *_SCALARS)}
        episode_rows: list[dict[str, Any]] = []
        global_stats = {k: Moments() for k in columns}
        global_image = ImageStats()
        offset = 0
        blocks = prefetch((np.asarray(r.rgb[start:start + _BLOCK_FRAMES])
                           for r in readers for start in range(0, r.frames, _BLOCK_FRAMES)))
        with H264Writer(tmp / video_rel, sel.fps, sel.height, sel.width, video) as vw:
            for ep_index, r in enumerate(readers):
                n = r.frames
                state = np.asarray(r.proprio[...], dtype=np.float32)
                action = np.asarray(r.action[...], dtype=np.float32)
                frame_index = np.arange(n, dtype=np.int64)
                ep_cols = {
                    "observation.state": state, "action": action,
                    "timestamp": (frame_index / sel.fps).astype(np.float32),
                    "frame_index": frame_index,
                    "episode_index": np.full(n, ep_index, dtype=np.int64),
                    "index": np.arange(offset, offset + n, dtype=np.int64),
                    "task_index": np.full(n, tasks.index(r.task), dtype=np.int64),
                }
                image = ImageStats()
                for start in range(0, n, _BLOCK_FRAMES):
                    block = next(blocks)  # frames start .. start + len(block) of r
                    vw.write(block)
                    image.add(block)
                    if progress is not None:
                        progress(offset + min(n, start + _BLOCK_FRAMES), total, "lerobot")
                row: dict[str, Any] = {
                    "episode_index": ep_index, "tasks": [r.task], "length": n,
                    "data/chunk_index": 0, "data/file_index": 0,
                    "dataset_from_index": offset, "dataset_to_index": offset + n,
                    f"videos/{CAMERA_KEY}/chunk_index": 0,
                    f"videos/{CAMERA_KEY}/file_index": 0,
                    f"videos/{CAMERA_KEY}/from_timestamp": offset / sel.fps,
                    f"videos/{CAMERA_KEY}/to_timestamp": (offset + n) / sel.fps,
                    "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                }
                for key, values in ep_cols.items():
                    columns[key].append(values)
                    m = Moments()
                    m.add(values.reshape(n, -1))
                    global_stats[key].merge(m)
                    for stat, v in m.stats().items():
                        row[f"stats/{key}/{stat}"] = v
                for stat, v in image.stats().items():
                    row[f"stats/{CAMERA_KEY}/{stat}"] = v
                global_image.merge(image)
                row["egoengine/episode_id"] = r.id
                episode_rows.append(row)
                offset += n
        if vw.num_frames != total:
            raise ExportError(f"{tmp / video_rel}: wrote {vw.num_frames} frames, expected "
                              f"{total}")

        def fixed(values: list[np.ndarray], dim: int) -> pa.Array:
            flat = pa.array(np.concatenate(values).reshape(-1), type=pa.float32())
            return pa.FixedSizeListArray.from_arrays(flat, dim)

        table = pa.table({
            "observation.state": fixed(columns["observation.state"], state_dim),
            "action": fixed(columns["action"], action_dim),
            **{k: pa.array(np.concatenate(columns[k])) for k in _SCALARS}})
        pq.write_table(table, tmp / data_rel, compression="snappy")
        pq.write_table(pa.Table.from_pylist(episode_rows), tmp / EPISODES_PATH,
                       compression="snappy")
        pq.write_table(pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                                 "task": pa.array(tasks, pa.string())}
                                ).replace_schema_metadata(_pandas_index_metadata(len(tasks))),
                       tmp / "meta/tasks.parquet")
        stats = {k: m.stats() for k, m in global_stats.items()}
        stats[CAMERA_KEY] = global_image.stats()
        (tmp / "meta/stats.json").write_text(json.dumps(stats, indent=2))
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": sel.robot_type,
            "total_episodes": len(readers), "total_frames": total, "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": max(DATA_FILES_SIZE_IN_MB, _size_mb(tmp / data_rel)),
            "video_files_size_in_mb": max(VIDEO_FILES_SIZE_IN_MB, _size_mb(tmp / video_rel)),
            "fps": _fps_value(sel.fps), "splits": {"train": f"0:{len(readers)}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": features,
        }
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4))
        (tmp / "meta/egoengine.json").write_text(json.dumps({
            "format": "lerobot", "export_version": EXPORT_VERSION, "repo_id": repo_id,
            "store": str(sel.store.root), "episodes": sel.attempts,
            "episode_ids": sel.ids, "video": video.to_dict()}, indent=2))
        files = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
    return {"format": "lerobot", "out": str(Path(out)), "repo_id": repo_id,
            "episodes": len(readers), "frames": total, "tasks": tasks, "files": files,
            "seconds": round(time.perf_counter() - started, 3)}


def _pandas_index_metadata(rows: int) -> dict[bytes, bytes]:
    """Schema metadata that makes pandas read ``task`` as the index of tasks.parquet, as
    LeRobot's own file (written from a DataFrame indexed by task) does."""
    meta = {"index_columns": ["task"], "column_indexes": [], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
         "numpy_type": "int64", "metadata": None},
        {"name": "task", "field_name": "task", "pandas_type": "unicode",
         "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow"}, "pandas_version": "2.0.0"}
    return {b"pandas": json.dumps(meta).encode()}
