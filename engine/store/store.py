"""The dataset store: committed robot-demonstration episodes in a Zarr v3 hierarchy.

Layout under the store root (paths are zarr keys, "/"-separated)::

    store.json                         {"format": "egoengine-store", "version": 1}
    attempts/<episode_id>/<attempt_id>/   zarr group: one write attempt (attempt_id = uuid4 hex)
        obs/rgb                [T,H,W,3] uint8    robot observation video, RGB, chunks (f,H,W,3)
        obs/proprio            [T,D]     float32  robot joint positions q_t (rad / m)
        action                 [T,A]     float32  position targets applied at step t
        object_poses           [T,K,4,4] float64  T_world_obj per object (world frame, metres)
        masks/robot_visible    [T,H,W]   bool     optional: robot pixels visible in obs/rgb
        (group attrs: episode_id, attempt, complete, frames, fps, source, task, object_names,
         image_size, arrays, metrics, provenance, writer, created_at, created_unix, completed_at)
    commits/<episode_id>.json          the commit record (below), written last

Commit protocol (:meth:`DatasetStore.write_episode`):

1. validate every argument (nothing is written on a bad input);
2. write a fresh attempt group: metadata with ``complete: false``, then every array, then
   the group attrs are rewritten with ``complete: true``. A writer only ever writes inside its
   own attempt group, so no two writers share a chunk, a shard or a metadata document
   (parent groups are created with put-if-absent and are identical for everyone);
3. write the commit record ``{"version", "episode_id", "attempt", "frames", "committed_at",
   "summary"}`` atomically (temp file in the same folder, fsync, ``os.replace``).

Readers see an episode only when its commit record exists **and** the attempt it names is
``complete`` with the same frame count. Re-committing an id replaces the record (last writer
wins); the previous attempt becomes garbage, removed by :meth:`DatasetStore.gc` once it is older
than a grace period. Zarr groups are never renamed or moved; shared arrays are never appended to
or resized; there is no consolidated metadata (it would go stale).

Where it lives: ``root`` is a local folder, or an fsspec URL (``s3://bucket/prefix``,
``gs://…``, ``memory://…``; ``file://`` is a local folder). All array and group I/O goes
through a zarr ``Store`` object (``LocalStore`` for a folder, ``FsspecStore`` for a URL).
The few non-zarr operations (the commit record and store.json, listing ids, deleting a
garbage attempt, ages) go through :class:`_LocalFiles` (POSIX: temp file + fsync +
``os.replace``) or :class:`_FsspecFiles` (object storage: one PUT per commit record —
atomic per object, readers see the old or the new record —, LIST without a listings cache,
GET, DELETE of a prefix, LastModified). The protocol is the same on both: every writer
writes only under its own attempt prefix, and the commit record is written last.
Credentials and endpoints come from the filesystem's usual configuration (for S3:
``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` / ``AWS_ENDPOINT_URL``) or
``storage_options``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import shutil
import socket
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import ZstdCodec
from zarr.storage import LocalStore

from .hashing import is_temp_name, to_jsonable

__all__ = ["ATTEMPTS_DIR", "COMMITS_DIR", "DEFAULT_GC_GRACE_S", "FORMAT", "STORE_FILE",
           "VERSION", "DatasetStore", "EpisodeInfo", "EpisodeNotFoundError", "EpisodeReader",
           "StoreError", "is_url"]

log = logging.getLogger(__name__)

FORMAT = "egoengine-store"
VERSION = 1
STORE_FILE = "store.json"
ATTEMPTS_DIR = "attempts"
COMMITS_DIR = "commits"
#: Attempts younger than this (seconds) are never garbage-collected: an in-flight writer.
DEFAULT_GC_GRACE_S = 3600.0

_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,199}")
_ATTEMPT_RE = re.compile(r"[0-9a-f]{32}")
_COMPRESSOR = ZstdCodec(level=3)
_POSE_ATOL = 1e-6  # last row of a pose must be [0, 0, 0, 1] within this
_ROT_ATOL = 1e-4  # |R^T R - I|_inf bound, as in the episode format

# Array paths inside an attempt group.
RGB, PROPRIO, ACTION, OBJECT_POSES, ROBOT_VISIBLE = (
    "obs/rgb", "obs/proprio", "action", "object_poses", "masks/robot_visible")


class StoreError(Exception):
    """The store cannot be opened or used (the message names the path)."""


class EpisodeNotFoundError(StoreError, KeyError):
    """No committed (and complete) episode with that id."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class EpisodeInfo:
    """One committed episode as listed by :meth:`DatasetStore.episodes`.

    ``sr`` is the episode's success (1.0 / 0.0, or a rate in [0, 1]): ``metrics["sr"]`` if
    numeric, else ``metrics["success"]`` if boolean, else ``None``. ``metrics`` holds the
    scalar entries of the episode's metrics. ``committed_at`` is ISO-8601 UTC.
    """

    id: str
    source: str
    task: str
    frames: int
    fps: float
    sr: float | None
    attempt: str
    committed_at: str
    metrics: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict."""
        return asdict(self)


class EpisodeReader:
    """Lazy view of one committed episode attempt. Arrays are zarr arrays (index them to
    read: ``reader.rgb[i]`` is frame i as uint8 [H,W,3]); ``robot_visible_mask`` is ``None``
    when the episode has none."""

    def __init__(self, group: zarr.Group, committed_at: str | None) -> None:
        self.group = group
        self.attrs: dict[str, Any] = dict(group.attrs)
        self.committed_at = committed_at
        self.id: str = self.attrs["episode_id"]
        self.attempt: str = self.attrs["attempt"]
        self.frames: int = int(self.attrs["frames"])
        self.fps: float = float(self.attrs["fps"])
        self.source: str = self.attrs["source"]
        self.task: str = self.attrs["task"]
        self.object_names: list[str] = list(self.attrs["object_names"])
        self.metrics: dict[str, Any] = dict(self.attrs.get("metrics", {}))
        self.provenance: dict[str, Any] = dict(self.attrs.get("provenance", {}))
        arrays = self.attrs.get("arrays", {})
        self.rgb: zarr.Array = group[RGB]  # type: ignore[assignment]
        self.proprio: zarr.Array = group[PROPRIO]  # type: ignore[assignment]
        self.action: zarr.Array = group[ACTION]  # type: ignore[assignment]
        self.object_poses: zarr.Array = group[OBJECT_POSES]  # type: ignore[assignment]
        self.robot_visible_mask: zarr.Array | None = (
            group[ROBOT_VISIBLE] if ROBOT_VISIBLE in arrays else None)  # type: ignore[assignment]

    def __len__(self) -> int:
        return self.frames

    def __repr__(self) -> str:
        return f"EpisodeReader({self.id!r}, attempt={self.attempt!r}, frames={self.frames})"


# ----------------------------------------------------------------------- local helpers
class _LocalFiles:
    """POSIX-filesystem helpers for the non-zarr objects of the store (commit records,
    store.json) and for listing / deleting. The only part tied to a local folder: an
    object-storage variant implements the same methods with PUT / GET / LIST / DELETE."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def read_bytes(self, key: str) -> bytes | None:
        """Content of ``key``, or ``None`` when it does not exist."""
        try:
            return (self.root / key).read_bytes()
        except (FileNotFoundError, NotADirectoryError):
            return None

    def write_atomic(self, key: str, data: bytes) -> None:
        """Replace ``key`` by ``data`` atomically: temp file in the same folder, fsync,
        ``os.replace``, fsync of the folder. Readers see the old or the new content."""
        path = self.root / key
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.parent / f".{path.name}.{uuid.uuid4().hex}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view):]
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        try:  # make the rename durable; not possible on every platform
            dir_fd = os.open(path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(dir_fd)
        except OSError:
            pass
        finally:
            os.close(dir_fd)

    def list_names(self, prefix: str) -> list[str]:
        """Sorted names directly under ``prefix`` (empty when it does not exist)."""
        try:
            return sorted(os.listdir(self.root / prefix))
        except (FileNotFoundError, NotADirectoryError):
            return []

    def age_s(self, key: str) -> float | None:
        """Seconds since ``key`` was last modified, or ``None`` when it does not exist."""
        try:
            return time.time() - (self.root / key).stat().st_mtime
        except FileNotFoundError:
            return None

    def remove_tree(self, key: str) -> None:
        """Delete ``key`` and everything under it (missing is fine)."""
        shutil.rmtree(self.root / key, ignore_errors=True)

    def remove_file(self, key: str) -> None:
        """Delete the file ``key`` (missing is fine)."""
        (self.root / key).unlink(missing_ok=True)

    def exists(self) -> bool:
        """Whether the store's folder exists."""
        return self.root.is_dir()

    def is_file(self) -> bool:
        """Whether the root is a plain file (not a store)."""
        return self.root.exists() and not self.root.is_dir()

    def make_root(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)


class _FsspecFiles:
    """The same operations on an fsspec filesystem (object storage: S3, GCS, …). Listings
    are never cached (another process may have committed since), writes are one PUT."""

    def __init__(self, fs: Any, root: str) -> None:
        self.fs, self.root = fs, root.rstrip("/")

    def _path(self, key: str) -> str:
        return f"{self.root}/{key}" if key else self.root

    def read_bytes(self, key: str) -> bytes | None:
        try:
            return bytes(self.fs.cat_file(self._path(key)))
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            return None

    def write_atomic(self, key: str, data: bytes) -> None:
        """One PUT: on object storage an object appears whole or not at all."""
        self.fs.pipe_file(self._path(key), data)

    def list_names(self, prefix: str) -> list[str]:
        path = self._path(prefix)
        try:
            names = self.fs.ls(path, detail=False)  # the filesystem keeps no listings cache
        except (FileNotFoundError, NotADirectoryError):
            return []
        return sorted({n.rstrip("/").rsplit("/", 1)[-1] for n in names
                       if n.rstrip("/") != path})

    def age_s(self, key: str) -> float | None:
        try:
            info = self.fs.info(self._path(key))
        except FileNotFoundError:
            return None
        t = info.get("LastModified") or info.get("mtime") or info.get("created")
        if t is None:
            return None
        return time.time() - (t.timestamp() if isinstance(t, datetime) else float(t))

    def remove_tree(self, key: str) -> None:
        try:
            self.fs.rm(self._path(key), recursive=True)
        except FileNotFoundError:
            pass

    def remove_file(self, key: str) -> None:
        try:
            self.fs.rm_file(self._path(key))
        except FileNotFoundError:
            pass

    def exists(self) -> bool:
        return bool(self.list_names("")) or self.fs.isdir(self.root)

    def is_file(self) -> bool:
        return self.fs.isfile(self.root)

    def make_root(self) -> None:
        """Nothing to make: a prefix exists once an object is under it."""


def is_url(root: str | os.PathLike[str]) -> bool:
    """Whether ``root`` names an fsspec URL (``s3://…``) rather than a local folder
    (``file://…`` counts as a local folder)."""
    text = os.fspath(root)
    return "://" in text and not text.startswith("file://")


# ---------------------------------------------------------------------------- helpers
def _now() -> tuple[str, float]:
    """(ISO-8601 UTC with milliseconds, unix seconds) of now."""
    t = time.time()
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds"), t


def _check_episode_id(episode_id: Any) -> str:
    if not isinstance(episode_id, str) or not _ID_RE.fullmatch(episode_id):
        raise ValueError(f"episode_id: {episode_id!r} is not a valid id (1-200 characters "
                         "of A-Z a-z 0-9 _ . -, starting with a letter or digit)")
    return episode_id


def _describe(a: np.ndarray) -> str:
    return f"{a.dtype} array of shape {tuple(a.shape)}"


def _array(name: str, value: Any, ndim: int, layout: str) -> np.ndarray:
    """``value`` as a numpy array with ``ndim`` dimensions (ValueError naming ``name``)."""
    try:
        a = np.asarray(value)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{name}: not an array ({e})") from None
    if a.ndim != ndim:
        raise ValueError(f"{name}: expected {layout}, got {_describe(a)}")
    return a


def _check_float(name: str, a: np.ndarray, layout: str, dtype: type) -> np.ndarray:
    """Float array cast to ``dtype``, finite (ValueError naming ``name``)."""
    if a.dtype.kind != "f":
        raise ValueError(f"{name}: expected a float array {layout}, got {_describe(a)}")
    out = a.astype(dtype, copy=False)
    bad = ~np.isfinite(out.reshape(out.shape[0], -1)).all(axis=1)
    if bad.any():
        frames = np.flatnonzero(bad)
        raise ValueError(f"{name}: NaN or inf in {frames.size} frame(s), first at frame "
                         f"{int(frames[0])}")
    return out


def _jsonable(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{name}: expected a dict, got {type(value).__name__}")
    try:
        return to_jsonable(value, name)
    except (TypeError, ValueError) as e:
        raise ValueError(str(e)) from None


def _success_rate(metrics: Mapping[str, Any]) -> float | None:
    sr = metrics.get("sr")
    if isinstance(sr, (int, float)) and not isinstance(sr, bool):
        return float(sr)
    success = metrics.get("success")
    if isinstance(success, bool):
        return 1.0 if success else 0.0
    return None


def _scalar_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items()
            if v is None or isinstance(v, (bool, int, float, str))}


@dataclass(frozen=True)
class _Episode:
    """Validated, normalised inputs of one episode."""

    rgb: np.ndarray
    proprio: np.ndarray
    action: np.ndarray
    object_poses: np.ndarray
    object_names: list[str]
    robot_visible_mask: np.ndarray | None
    fps: float
    source: str
    task: str
    metrics: dict[str, Any]
    provenance: dict[str, Any]

    @property
    def frames(self) -> int:
        return int(self.rgb.shape[0])


def validate_episode_inputs(*, rgb: Any, proprio: Any, action: Any, object_poses: Any,
                            object_names: Sequence[str], robot_visible_mask: Any = None,
                            fps: Any, source: Any, task: Any, metrics: Any,
                            provenance: Any) -> _Episode:
    """Check the arguments of :meth:`DatasetStore.write_episode`; raises ``ValueError``
    naming the first bad argument."""
    rgb_a = _array("rgb", rgb, 4, "uint8 [T,H,W,3]")
    if rgb_a.dtype != np.uint8 or rgb_a.shape[3] != 3:
        raise ValueError(f"rgb: expected uint8 [T,H,W,3], got {_describe(rgb_a)}")
    frames, height, width = (int(x) for x in rgb_a.shape[:3])
    if frames < 1 or height < 1 or width < 1:
        raise ValueError(f"rgb: needs at least one frame of at least 1x1 pixels, got "
                         f"{_describe(rgb_a)}")

    def same_length(name: str, a: np.ndarray) -> None:
        if a.shape[0] != frames:
            raise ValueError(f"{name}: has {a.shape[0]} frames but rgb has {frames} "
                             "(every per-frame array needs the same T)")

    arrays: dict[str, np.ndarray] = {}
    for name, value in (("proprio", proprio), ("action", action)):
        a = _array(name, value, 2, "float32 [T,D]")
        same_length(name, a)
        if a.shape[1] < 1:
            raise ValueError(f"{name}: needs at least one value per frame, got {_describe(a)}")
        arrays[name] = _check_float(name, a, "[T,D]", np.float32)

    poses = _array("object_poses", object_poses, 4, "float64 [T,K,4,4]")
    if poses.shape[2:] != (4, 4):
        raise ValueError(f"object_poses: expected float64 [T,K,4,4], got {_describe(poses)}")
    same_length("object_poses", poses)
    poses = _check_float("object_poses", poses, "[T,K,4,4]", np.float64)
    if isinstance(object_names, str) or not isinstance(object_names, Sequence):
        raise ValueError(f"object_names: expected a list of names, got "
                         f"{type(object_names).__name__}")
    names = list(object_names)
    if len(names) != poses.shape[1]:
        raise ValueError(f"object_names: {len(names)} names for {poses.shape[1]} objects in "
                         "object_poses")
    if any(not isinstance(n, str) or not n for n in names) or len(set(names)) != len(names):
        raise ValueError(f"object_names: names must be unique non-empty strings, got {names}")
    if poses.size:
        last = np.abs(poses[:, :, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
        rot = poses[:, :, :3, :3]
        err = np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max(axis=(-1, -2))
        bad = (last > _POSE_ATOL) | (err > _ROT_ATOL) | (np.linalg.det(rot) <= 0)
        if bad.any():
            t, k = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(f"object_poses: frame {t}, object {names[k]!r} is not a rigid "
                             "transform (last row [0,0,0,1], rotation orthonormal, det +1)")

    mask = None
    if robot_visible_mask is not None:
        mask = _array("robot_visible_mask", robot_visible_mask, 3, "bool [T,H,W]")
        if mask.dtype != np.bool_ or mask.shape[1:] != (height, width):
            raise ValueError(f"robot_visible_mask: expected bool [T,{height},{width}] "
                             f"(rgb's size), got {_describe(mask)}")
        same_length("robot_visible_mask", mask)

    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(float(fps)) and float(fps) > 0):
        raise ValueError(f"fps: expected a positive number of frames per second, got {fps!r}")
    for name, value in (("source", source), ("task", task)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{name}: expected a non-empty string, got {value!r}")
    return _Episode(rgb=np.ascontiguousarray(rgb_a), proprio=arrays["proprio"],
                    action=arrays["action"], object_poses=poses, object_names=names,
                    robot_visible_mask=mask, fps=float(fps), source=source, task=task,
                    metrics=_jsonable("metrics", metrics),
                    provenance=_jsonable("provenance", provenance))


# ------------------------------------------------------------------------------ store
class DatasetStore:
    """A Zarr v3 store of committed episodes in the folder ``root`` (layout and commit
    protocol: module docstring). Safe for many concurrent writer processes.

    ``create=True`` makes the store when ``root`` is missing or an empty folder (writing
    ``store.json`` once); otherwise a folder without ``store.json`` raises
    :class:`StoreError`. ``rgb_frames_per_chunk`` sets how many frames one rgb / mask
    chunk holds (1: cheapest random access to single frames).
    """

    def __init__(self, root: str | os.PathLike[str], *, create: bool = False,
                 read_only: bool = False, rgb_frames_per_chunk: int = 1,
                 storage_options: Mapping[str, Any] | None = None) -> None:
        if create and read_only:
            raise ValueError("create=True and read_only=True exclude each other")
        if rgb_frames_per_chunk < 1:
            raise ValueError(f"rgb_frames_per_chunk: must be >= 1, got {rgb_frames_per_chunk}")
        self.rgb_frames_per_chunk = int(rgb_frames_per_chunk)
        self.read_only = read_only
        self.storage_options = dict(storage_options or {})
        text = os.fspath(root)
        self.root: Path | str
        if is_url(text):  # object storage through fsspec
            import fsspec
            from zarr.storage import FsspecStore

            self.root = text.rstrip("/")
            # never a cached LIST: another writer may have committed since
            opts = {**self.storage_options, "use_listings_cache": False}
            try:
                fs, path = fsspec.core.url_to_fs(self.root, **opts)
            except (ImportError, ValueError) as e:
                raise StoreError(f"{self.root}: cannot open this URL ({e}); for s3:// "
                                 "install the s3 extra (pip install '.[s3]')") from None
            self._files: _LocalFiles | _FsspecFiles = _FsspecFiles(fs, path)
            self._open_or_create(create)
            self._zstore: Any = FsspecStore.from_url(self.root, storage_options=opts,
                                                     read_only=read_only)
        else:
            self.root = Path(text[len("file://"):] if text.startswith("file://") else text)
            self._files = _LocalFiles(self.root)
            self._open_or_create(create)
            self._zstore = LocalStore(self.root, read_only=read_only)

    @property
    def is_remote(self) -> bool:
        """Whether the store is on object storage (an fsspec URL)."""
        return isinstance(self._files, _FsspecFiles)

    def _where(self, key: str = "") -> str:
        """``root/key`` for messages."""
        return f"{self.root}/{key}" if key else str(self.root)

    def __repr__(self) -> str:
        return f"DatasetStore({str(self.root)!r})"

    def __getstate__(self) -> dict[str, Any]:
        return {"root": self.root, "read_only": self.read_only,
                "rgb_frames_per_chunk": self.rgb_frames_per_chunk,
                "storage_options": self.storage_options}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["root"], read_only=state["read_only"],  # type: ignore[misc]
                      rgb_frames_per_chunk=state["rgb_frames_per_chunk"],
                      storage_options=state.get("storage_options"))

    def _open_or_create(self, create: bool) -> None:
        root = self._where()
        if self._files.is_file():
            raise StoreError(f"{root}: is a file, not a dataset store folder")
        raw = self._files.read_bytes(STORE_FILE)
        if raw is None:
            if not create:
                if not self._files.exists():
                    raise StoreError(f"{root}: no such dataset store (the folder does not "
                                     "exist)")
                raise StoreError(f"{root}: not a dataset store (no {STORE_FILE})")
            self._files.make_root()
            # temp files of a concurrent creator's store.json do not count as content
            if [n for n in self._files.list_names("") if not is_temp_name(n)]:
                raw = self._files.read_bytes(STORE_FILE)  # another creator may have won
                if raw is None:
                    raise StoreError(f"{root}: not empty and not a dataset store (no "
                                     f"{STORE_FILE}); refusing to create a store there")
            if raw is None:
                self._files.write_atomic(STORE_FILE, json.dumps(
                    {"format": FORMAT, "version": VERSION}).encode())
                return
        try:
            meta = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise StoreError(f"{self._where(STORE_FILE)}: not valid JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise StoreError(f"{self._where(STORE_FILE)}: not an {FORMAT} store file")
        if meta.get("version") != VERSION:
            raise StoreError(f"{self._where(STORE_FILE)}: store version {meta.get('version')!r} "
                             f"is not supported (this code reads version {VERSION})")

    # -------------------------------------------------------------------- writing
    def write_episode(self, episode_id: str, *, rgb: Any, proprio: Any, action: Any,
                      object_poses: Any, object_names: Sequence[str],
                      robot_visible_mask: Any = None, fps: float, source: str, task: str,
                      metrics: dict[str, Any], provenance: dict[str, Any]) -> str:
        """Write one episode in full, then commit it; returns the attempt id.

        Arrays: ``rgb`` uint8 [T,H,W,3]; ``proprio`` [T,D] and ``action`` [T,A] float
        (stored float32); ``object_poses`` [T,K,4,4] float ``T_world_obj`` (stored float64)
        for the K ``object_names``; ``robot_visible_mask`` bool [T,H,W] or ``None``. ``fps``
        in frames per second. ``metrics`` / ``provenance`` are JSON-able dicts. Raises
        ``ValueError`` naming the bad argument before anything is written. Re-writing an id
        replaces its committed episode (last commit wins).
        """
        self._check_writable()
        _check_episode_id(episode_id)
        ep = validate_episode_inputs(
            rgb=rgb, proprio=proprio, action=action, object_poses=object_poses,
            object_names=object_names, robot_visible_mask=robot_visible_mask, fps=fps,
            source=source, task=task, metrics=metrics, provenance=provenance)
        attempt = uuid.uuid4().hex
        try:
            self._write_attempt(episode_id, attempt, ep)
        except BaseException:
            try:  # our own attempt only; a kill leaves it to gc()
                self._files.remove_tree(self._attempt_key(episode_id, attempt))
            except OSError:
                pass
            raise
        self._commit(episode_id, attempt, ep)
        return attempt

    def _check_writable(self) -> None:
        if self.read_only:
            raise StoreError(f"{self.root}: store opened read-only")

    @staticmethod
    def _attempt_key(episode_id: str, attempt: str) -> str:
        return f"{ATTEMPTS_DIR}/{episode_id}/{attempt}"

    @staticmethod
    def _commit_key(episode_id: str) -> str:
        return f"{COMMITS_DIR}/{episode_id}.json"

    def _write_attempt(self, episode_id: str, attempt: str, ep: _Episode) -> None:
        """Write the attempt group (not committed): attrs with ``complete: false``, the
        arrays, then ``complete: true``."""
        frames, height, width = ep.rgb.shape[:3]
        f = min(self.rgb_frames_per_chunk, frames)
        specs: list[tuple[str, np.ndarray, tuple[int, ...]]] = [
            (RGB, ep.rgb, (f, height, width, 3)),
            (PROPRIO, ep.proprio, ep.proprio.shape),
            (ACTION, ep.action, ep.action.shape),
            (OBJECT_POSES, ep.object_poses, (frames, max(1, ep.object_poses.shape[1]), 4, 4)),
        ]
        if ep.robot_visible_mask is not None:
            specs.append((ROBOT_VISIBLE, ep.robot_visible_mask, (f, height, width)))
        created_at, created_unix = _now()
        attrs: dict[str, Any] = {
            "egoengine": {"kind": "episode-attempt", "store_version": VERSION},
            "episode_id": episode_id, "attempt": attempt, "complete": False,
            "frames": frames, "fps": ep.fps, "source": ep.source, "task": ep.task,
            "object_names": ep.object_names, "image_size": [int(height), int(width)],
            "arrays": {path: {"shape": list(a.shape), "dtype": str(a.dtype)}
                       for path, a, _ in specs},
            "metrics": ep.metrics, "provenance": ep.provenance,
            "writer": _writer_info(), "created_at": created_at, "created_unix": created_unix,
        }
        group = zarr.create_group(store=self._zstore, path=self._attempt_key(episode_id, attempt),
                                  attributes=attrs, overwrite=False)
        for path, data, chunks in specs:
            arr = group.create_array(path, shape=data.shape, dtype=data.dtype,
                                     chunks=tuple(int(c) for c in chunks),
                                     compressors=_COMPRESSOR, fill_value=0,
                                     overwrite=False)
            arr[...] = data
        group.update_attributes({"complete": True, "completed_at": _now()[0]})

    def _commit(self, episode_id: str, attempt: str, ep: _Episode) -> None:
        """Write the commit record atomically (the episode becomes visible)."""
        record = {
            "version": VERSION, "episode_id": episode_id, "attempt": attempt,
            "frames": ep.frames, "committed_at": _now()[0],
            "summary": {"source": ep.source, "task": ep.task, "fps": ep.fps,
                        "sr": _success_rate(ep.metrics),
                        "metrics": _scalar_metrics(ep.metrics)},
        }
        data = json.dumps(record, indent=1, sort_keys=True).encode()
        self._files.write_atomic(self._commit_key(episode_id), data)

    # -------------------------------------------------------------------- reading
    def _read_commit(self, episode_id: str) -> dict[str, Any] | None:
        """The commit record of ``episode_id``, or ``None`` (missing or malformed)."""
        raw = self._files.read_bytes(self._commit_key(episode_id))
        if raw is None:
            return None
        try:
            record = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            log.warning("%s: commit record of %r is not valid JSON; episode hidden",
                        self.root, episode_id)
            return None
        if (not isinstance(record, dict) or record.get("episode_id") != episode_id
                or not isinstance(record.get("attempt"), str)
                or not _ATTEMPT_RE.fullmatch(record["attempt"])
                or not isinstance(record.get("frames"), int)):
            log.warning("%s: commit record of %r is malformed; episode hidden",
                        self.root, episode_id)
            return None
        return record

    def _open_attempt(self, episode_id: str, attempt: str) -> zarr.Group | None:
        """The attempt group, or ``None`` when it does not exist."""
        try:
            return zarr.open_group(store=self._zstore, path=self._attempt_key(episode_id,
                                                                              attempt),
                                   mode="r", use_consolidated=False)
        except (FileNotFoundError, zarr.errors.BaseZarrError, KeyError, ValueError):
            return None

    def _committed(self, episode_id: str) -> tuple[dict[str, Any], zarr.Group] | None:
        """(commit record, complete attempt group) of a visible episode, else ``None``."""
        record = self._read_commit(episode_id)
        if record is None:
            return None
        group = self._open_attempt(episode_id, record["attempt"])
        if group is None:
            log.warning("%s: episode %r is committed to attempt %s, which is missing; "
                        "episode hidden", self.root, episode_id, record["attempt"])
            return None
        attrs = group.attrs
        if (attrs.get("complete") is not True or attrs.get("frames") != record["frames"]
                or attrs.get("episode_id") != episode_id):
            log.warning("%s: episode %r: attempt %s is incomplete; episode hidden",
                        self.root, episode_id, record["attempt"])
            return None
        return record, group

    def _committed_ids(self) -> list[str]:
        return [name[:-5] for name in self._files.list_names(COMMITS_DIR)
                if name.endswith(".json") and not name.startswith(".")
                and _ID_RE.fullmatch(name[:-5])]

    def episodes(self) -> list[EpisodeInfo]:
        """The committed, complete episodes, sorted by id."""
        out = []
        for episode_id in self._committed_ids():
            found = self._committed(episode_id)
            if found is None:
                continue
            record, group = found
            attrs = group.attrs
            metrics = dict(attrs.get("metrics", {}))
            out.append(EpisodeInfo(
                id=episode_id, source=str(attrs["source"]), task=str(attrs["task"]),
                frames=int(record["frames"]), fps=float(attrs["fps"]),
                sr=_success_rate(metrics), attempt=record["attempt"],
                committed_at=str(record.get("committed_at", "")),
                metrics=_scalar_metrics(metrics)))
        return out

    def has_episode(self, episode_id: str) -> bool:
        """Whether ``episode_id`` is committed and complete."""
        return (isinstance(episode_id, str) and bool(_ID_RE.fullmatch(episode_id))
                and self._committed(episode_id) is not None)

    def open_episode(self, episode_id: str) -> EpisodeReader:
        """Lazy reader of the committed episode (raises :class:`EpisodeNotFoundError`)."""
        found = (self._committed(episode_id) if isinstance(episode_id, str)
                 and _ID_RE.fullmatch(episode_id) else None)
        if found is None:
            raise EpisodeNotFoundError(f"{self.root}: no committed episode {episode_id!r}")
        record, group = found
        return EpisodeReader(group, record.get("committed_at"))

    def open_attempt(self, episode_id: str, attempt: str) -> EpisodeReader:
        """Reader of one specific complete attempt (used by :class:`FrameIndex` to stay on
        the attempt it indexed). Raises :class:`EpisodeNotFoundError` once it is gone."""
        group = (self._open_attempt(episode_id, attempt)
                 if _ID_RE.fullmatch(episode_id) and _ATTEMPT_RE.fullmatch(attempt) else None)
        if group is None or group.attrs.get("complete") is not True:
            raise EpisodeNotFoundError(
                f"{self.root}: attempt {attempt} of episode {episode_id!r} is gone (re-committed "
                "and garbage-collected?); rebuild the index")
        record = self._read_commit(episode_id)
        committed_at = record.get("committed_at") if record and \
            record["attempt"] == attempt else None
        return EpisodeReader(group, committed_at)

    def info(self) -> dict[str, Any]:
        """Summary: root, format, version, episodes (id, source, task, frames, fps, sr, ...),
        num_episodes, num_frames."""
        episodes = self.episodes()
        return {"root": str(self.root), "format": FORMAT, "version": VERSION,
                "episodes": [e.to_dict() for e in episodes], "num_episodes": len(episodes),
                "num_frames": sum(e.frames for e in episodes)}

    # ------------------------------------------------------------------------- gc
    def gc(self, grace_s: float = DEFAULT_GC_GRACE_S) -> list[str]:
        """Delete attempts that no commit record references and that are older than
        ``grace_s`` seconds (so in-flight writers are spared), and stale temp files of
        interrupted commits. Returns the deleted attempts as ``"<episode_id>/<attempt>"``.

        Age is taken from the attempt's ``created_unix`` attr (the writer's clock), else
        from the folder's modification time. ``grace_s`` must exceed the longest write of
        one episode; a reader that holds a re-committed episode's old attempt open may see
        it vanish.
        """
        self._check_writable()
        if not (isinstance(grace_s, (int, float)) and math.isfinite(grace_s) and grace_s >= 0):
            raise ValueError(f"grace_s: must be a number >= 0, got {grace_s!r}")
        deleted: list[str] = []
        for episode_id in self._files.list_names(ATTEMPTS_DIR):
            if not _ID_RE.fullmatch(episode_id):
                continue
            for attempt in self._files.list_names(f"{ATTEMPTS_DIR}/{episode_id}"):
                if not _ATTEMPT_RE.fullmatch(attempt):
                    continue  # zarr.json of the episode group
                if self._is_referenced(episode_id, attempt):
                    continue
                age = self._attempt_age_s(episode_id, attempt)
                if age is None or age < grace_s:
                    continue
                if self._is_referenced(episode_id, attempt):  # re-check just before
                    continue
                self._files.remove_tree(self._attempt_key(episode_id, attempt))
                deleted.append(f"{episode_id}/{attempt}")
        for name in self._files.list_names(COMMITS_DIR):
            key = f"{COMMITS_DIR}/{name}"
            age = self._files.age_s(key)
            if name.startswith(".") and is_temp_name(name) and age is not None \
                    and age >= grace_s:
                self._files.remove_file(key)
        return deleted

    def _is_referenced(self, episode_id: str, attempt: str) -> bool:
        record = self._read_commit(episode_id)
        if record is not None:
            return record["attempt"] == attempt
        # a record that exists but does not parse: keep everything of that id
        return self._files.read_bytes(self._commit_key(episode_id)) is not None

    def _attempt_age_s(self, episode_id: str, attempt: str) -> float | None:
        group = self._open_attempt(episode_id, attempt)
        created = group.attrs.get("created_unix") if group is not None else None
        if isinstance(created, (int, float)) and not isinstance(created, bool):
            return time.time() - float(created)
        return self._files.age_s(self._attempt_key(episode_id, attempt))


def _writer_info() -> dict[str, Any]:
    """Who wrote an attempt: versions, host, pid."""
    from engine import __version__

    return {"engine_version": __version__, "zarr_version": zarr.__version__,
            "numpy_version": np.__version__, "host": socket.gethostname(), "pid": os.getpid()}
