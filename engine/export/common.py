"""What both exporters share: the error type, the episode selection (every selected episode
must agree on fps, image size, column counts and names), per-feature statistics, and the
output folder that appears only when complete.

Output protocol (:func:`staged_output`): nothing is written at ``out`` until the export is
done. The exporter writes into a hidden sibling ``.<name>.partial-<hex>``; on success that
folder is renamed to ``out``. An existing empty ``out`` is replaced; an existing non-empty
one is refused (:class:`ExportError`) unless ``overwrite=True``, in which case it is moved
aside, the new folder renamed in, and only then the old one deleted. On any error the
partial folder is removed and ``out`` is as it was.
"""

from __future__ import annotations

import os
import queue
import shutil
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from engine.errors import EgoEngineError

__all__ = ["EXPORT_VERSION", "ExportError", "ImageStats", "Moments", "ProgressFn", "Selection",
           "check_out", "prefetch", "select_episodes", "staged_output"]

#: Bumped by hand whenever an exporter's output changes for the same inputs (part of the
#: export flow's cache key).
EXPORT_VERSION = "1"

#: ``progress(done, total, stage)``: the CLI's :class:`engine.cli.Progress` fits.
ProgressFn = Callable[[int, int, str], None]


T = TypeVar("T")


class ExportError(EgoEngineError, ValueError):
    """An export cannot be made: a bad store, an unknown episode, episodes that do not fit
    one dataset, an existing output (the message names which)."""


@dataclass(frozen=True)
class Selection:
    """The episodes of one export, in export order (``episode_index`` = position), and what
    they share."""

    store: Any  # DatasetStore
    ids: list[str]
    attempts: dict[str, str]  # id -> committed attempt (the content address)
    fps: float
    height: int
    width: int
    proprio_names: list[str]
    action_names: list[str]
    robot_type: str | None
    object_names: list[str] | None  # None: the episodes name different objects
    frames: list[int]

    @property
    def total_frames(self) -> int:
        return int(sum(self.frames))


def _open_store(store: Any) -> Any:
    from engine.store.store import DatasetStore, StoreError

    if isinstance(store, DatasetStore):
        return store
    try:
        return DatasetStore(store, read_only=True)
    except StoreError as e:
        raise ExportError(str(e)) from None


def select_episodes(store: Any, episodes: Sequence[str] | None = None) -> Selection:
    """The committed episodes ``episodes`` of ``store`` (a :class:`DatasetStore` or its
    path; ``None``/empty: all, sorted by id), checked to fit one dataset. Raises
    :class:`ExportError` for a bad store, an unknown id, a repeated id, no episodes, or
    episodes that differ in fps / image size / proprio or action columns / robot type."""
    ds = _open_store(store)
    committed = {e.id: e for e in ds.episodes()}
    if episodes:
        ids = list(episodes)
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        if repeated:
            raise ExportError(f"episodes: {repeated} given more than once")
        unknown = [i for i in ids if i not in committed]
        if unknown:
            known = sorted(committed)
            shown = ", ".join(known[:10]) + (" ..." if len(known) > 10 else "")
            raise ExportError(f"{ds.root}: no committed episode {unknown[0]!r} "
                              f"(the store has {len(known)}: {shown or 'none'})")
    else:
        ids = sorted(committed)
    if not ids:
        raise ExportError(f"{ds.root}: the store has no committed episodes to export")
    readers = [ds.open_episode(i) for i in ids]
    first = readers[0]
    height, width = (int(x) for x in first.rgb.shape[1:3])
    dims = (int(first.proprio.shape[1]), int(first.action.shape[1]))

    def names(reader: Any, attr: str, count: int, prefix: str) -> list[str]:
        given = getattr(reader, attr)
        return list(given) if given is not None else [f"{prefix}_{k}" for k in range(count)]

    proprio_names = names(first, "proprio_names", dims[0], "proprio")
    action_names = names(first, "action_names", dims[1], "action")
    for r in readers[1:]:
        what = None
        if r.fps != first.fps:
            what = f"fps {r.fps:g} (episode {first.id!r}: {first.fps:g})"
        elif tuple(r.rgb.shape[1:3]) != (height, width):
            what = f"image size {tuple(r.rgb.shape[1:3])} (episode {first.id!r}: " \
                   f"{(height, width)})"
        elif (int(r.proprio.shape[1]), int(r.action.shape[1])) != dims:
            what = f"proprio/action columns {(r.proprio.shape[1], r.action.shape[1])} " \
                   f"(episode {first.id!r}: {dims})"
        elif names(r, "proprio_names", dims[0], "proprio") != proprio_names \
                or names(r, "action_names", dims[1], "action") != action_names:
            what = f"proprio/action names (episode {first.id!r} has others)"
        elif r.robot_type != first.robot_type:
            what = f"robot_type {r.robot_type!r} (episode {first.id!r}: {first.robot_type!r})"
        if what:
            raise ExportError(f"{ds.root}: episode {r.id!r} does not fit one dataset with "
                              f"the others: {what}; export them separately (--episodes)")
    objects = first.object_names if all(r.object_names == first.object_names
                                        for r in readers) else None
    return Selection(store=ds, ids=ids, attempts={r.id: r.attempt for r in readers},
                     fps=float(first.fps), height=height, width=width,
                     proprio_names=proprio_names, action_names=action_names,
                     robot_type=first.robot_type, object_names=objects,
                     frames=[r.frames for r in readers])


class Moments:
    """Running per-column min / max / mean / std / count of rows [n, D] (float64 sums)."""

    def __init__(self) -> None:
        self.count = 0
        self.sum: np.ndarray | None = None
        self.sumsq: np.ndarray | None = None
        self.min: np.ndarray | None = None
        self.max: np.ndarray | None = None

    def add(self, x: np.ndarray) -> None:
        """Add rows ``x`` [n, D]."""
        a = np.asarray(x, dtype=np.float64)
        s, sq, lo, hi = a.sum(axis=0), np.square(a).sum(axis=0), a.min(axis=0), a.max(axis=0)
        if self.sum is None:
            self.sum, self.sumsq, self.min, self.max = s, sq, lo, hi
        else:
            self.sum, self.sumsq = self.sum + s, self.sumsq + sq
            self.min, self.max = np.minimum(self.min, lo), np.maximum(self.max, hi)
        self.count += int(a.shape[0])

    def merge(self, other: Moments) -> None:
        """Add ``other``'s rows to these."""
        if other.sum is None:
            return
        if self.sum is None:
            self.count, self.sum, self.sumsq = other.count, other.sum, other.sumsq
            self.min, self.max = other.min, other.max
            return
        self.count += other.count
        self.sum, self.sumsq = self.sum + other.sum, self.sumsq + other.sumsq
        self.min, self.max = np.minimum(self.min, other.min), np.maximum(self.max, other.max)

    def stats(self) -> dict[str, list[Any]]:
        """``{"min", "max", "mean", "std", "count"}`` as lists ([D] each, count [1])."""
        if self.sum is None or self.sumsq is None or self.min is None or self.max is None:
            raise ValueError("no rows added")
        mean = self.sum / self.count
        std = np.sqrt(np.maximum(self.sumsq / self.count - np.square(mean), 0.0))
        return {"min": self.min.tolist(), "max": self.max.tolist(), "mean": mean.tolist(),
                "std": std.tolist(), "count": [int(self.count)]}


class ImageStats:
    """Exact per-channel statistics of uint8 RGB frames, from 256-bin histograms (OpenCV's
    ``calcHist``: one pass, no float copy of the frames). Values are reported divided by
    255 (LeRobot's image statistics are of pixels in [0, 1]), shaped [3, 1, 1]; ``count``
    is the number of frames."""

    def __init__(self) -> None:
        self.hist = np.zeros((3, 256), dtype=np.float64)
        self.frames = 0

    def add(self, block: np.ndarray) -> None:
        """Add frames [n, H, W, 3] uint8."""
        import cv2

        n, h, w = block.shape[:3]
        image = np.ascontiguousarray(block).reshape(n * h, w, 3)
        for c in range(3):
            self.hist[c] += cv2.calcHist([image], [c], None, [256], [0, 256]).reshape(256)
        self.frames += int(n)

    def merge(self, other: ImageStats) -> None:
        self.hist += other.hist
        self.frames += other.frames

    def stats(self) -> dict[str, list[Any]]:
        """``{"min", "max", "mean", "std", "count"}`` (pixel values / 255, [3,1,1])."""
        if self.frames == 0:
            raise ValueError("no frames added")
        values = np.arange(256, dtype=np.float64) / 255.0
        total = self.hist.sum(axis=1)
        mean = self.hist @ values / total
        var = self.hist @ np.square(values) / total - np.square(mean)
        present = self.hist > 0
        lo = np.array([values[np.flatnonzero(p)[0]] for p in present])
        hi = np.array([values[np.flatnonzero(p)[-1]] for p in present])

        def out(v: np.ndarray) -> list[Any]:
            return np.asarray(v, dtype=np.float64).reshape(3, 1, 1).tolist()

        return {"min": out(lo), "max": out(hi), "mean": out(mean),
                "std": out(np.sqrt(np.maximum(var, 0.0))), "count": [self.frames]}


def prefetch(items: Iterable[T], depth: int = 2) -> Iterator[T]:
    """Iterate ``items`` produced by a background thread, at most ``depth`` ahead: reading
    the store (zarr decompression) overlaps with the encoder's work. An exception in the
    producer is raised here; leaving the loop early stops the producer."""
    q: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put(("item", item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(("done", None))
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            q.put(("error", e))

    thread = threading.Thread(target=produce, name="export-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            kind, value = q.get()
            if kind == "done":
                return
            if kind == "error":
                raise value
            yield value
    finally:
        stop.set()
        while thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                pass
            thread.join(timeout=0.05)


def check_out(out: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """``out`` as a Path if an export may be written there (missing, an empty folder, or
    ``overwrite``), else :class:`ExportError`."""
    path = Path(out)
    if path.exists():
        if not path.is_dir():
            raise ExportError(f"{path}: exists and is not a folder")
        if any(path.iterdir()) and not overwrite:
            raise ExportError(f"{path}: exists and is not empty (choose another output or "
                              "pass overwrite / --overwrite)")
    return path


@contextmanager
def staged_output(out: str | os.PathLike[str], *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh partial folder beside ``out``; on success it becomes ``out`` (module
    docstring: nothing at ``out`` changes unless the export completes)."""
    target = check_out(out, overwrite=overwrite)
    target.absolute().parent.mkdir(parents=True, exist_ok=True)
    partial = target.absolute().parent / f".{target.name}.partial-{uuid.uuid4().hex[:12]}"
    partial.mkdir()
    try:
        yield partial
        check_out(target, overwrite=overwrite)  # someone may have written there meanwhile
        old = None
        if target.exists():
            if any(target.iterdir()):
                old = target.absolute().parent / f".{target.name}.old-{uuid.uuid4().hex[:12]}"
                os.replace(target, old)
            else:
                target.rmdir()
        os.replace(partial, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
