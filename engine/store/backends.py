"""File backends of the dataset store: the few non-zarr operations (the commit record and
store.json, listing ids, deleting a garbage attempt, ages) on a local folder or on an fsspec
filesystem, behind one small protocol (:class:`FileBackend`).

Keys are ``"/"``-separated paths relative to the store root, the same on both backends, so
a store can be copied between a folder and a bucket. :class:`LocalFiles` writes through a
temp file + fsync + ``os.replace``; :class:`FsspecFiles` (object storage: S3, GCS, …) writes
one PUT per object, lists without a listings cache and reads ages from ``LastModified``.
No zarr and no numpy here (the artifact store shares :func:`write_file_atomic`).
"""

from __future__ import annotations

import os
import shutil
import time
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol

__all__ = ["FileBackend", "FsspecFiles", "LocalFiles", "fsync_dir", "is_url",
           "write_file_atomic"]


class FileBackend(Protocol):
    """What :class:`~engine.store.store.DatasetStore` needs besides zarr. ``key`` is a
    ``"/"``-separated path under the store root (``""`` is the root itself)."""

    def read_bytes(self, key: str) -> bytes | None:
        """Content of ``key``, or ``None`` when it does not exist."""
        ...

    def write_atomic(self, key: str, data: bytes) -> None:
        """Replace ``key`` by ``data``; a reader sees the old or the new content, whole."""
        ...

    def list_names(self, prefix: str) -> list[str]:
        """Sorted names directly under ``prefix`` (empty when it does not exist)."""
        ...

    def age_s(self, key: str) -> float | None:
        """Seconds since ``key`` was last modified, or ``None`` when unknown / missing."""
        ...

    def remove_tree(self, key: str) -> None:
        """Delete ``key`` and everything under it (missing is fine)."""
        ...

    def remove_file(self, key: str) -> None:
        """Delete the single object ``key`` (missing is fine)."""
        ...

    def exists(self) -> bool:
        """Whether the store root exists (a folder, or a prefix with objects under it)."""
        ...

    def is_file(self) -> bool:
        """Whether the root is a plain file / object (not a store)."""
        ...

    def make_root(self) -> None:
        """Create the root if the backend needs it (idempotent)."""
        ...


def is_url(root: str | os.PathLike[str]) -> bool:
    """Whether ``root`` names an fsspec URL (``s3://…``) rather than a local folder
    (``file://…`` counts as a local folder)."""
    text = os.fspath(root)
    return "://" in text and not text.startswith("file://")


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every platform allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_file_atomic(path: Path, data: bytes) -> None:
    """Replace the file ``path`` by ``data`` atomically: temp file
    ``.<name>.<32 hex>.tmp`` in the same folder, fsync, ``os.replace``, fsync of the
    folder. Readers see the old or the new content; an exception leaves no temp file."""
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
    fsync_dir(path.parent)


class LocalFiles:
    """:class:`FileBackend` on a POSIX folder ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def read_bytes(self, key: str) -> bytes | None:
        try:
            return (self.root / key).read_bytes()
        except (FileNotFoundError, NotADirectoryError):
            return None

    def write_atomic(self, key: str, data: bytes) -> None:
        """:func:`write_file_atomic` (parent folders made as needed)."""
        path = self.root / key
        path.parent.mkdir(parents=True, exist_ok=True)
        write_file_atomic(path, data)

    def list_names(self, prefix: str) -> list[str]:
        try:
            return sorted(os.listdir(self.root / prefix))
        except (FileNotFoundError, NotADirectoryError):
            return []

    def age_s(self, key: str) -> float | None:
        """From the file's mtime."""
        try:
            return time.time() - (self.root / key).stat().st_mtime
        except FileNotFoundError:
            return None

    def remove_tree(self, key: str) -> None:
        shutil.rmtree(self.root / key, ignore_errors=True)

    def remove_file(self, key: str) -> None:
        (self.root / key).unlink(missing_ok=True)

    def exists(self) -> bool:
        return self.root.is_dir()

    def is_file(self) -> bool:
        return self.root.exists() and not self.root.is_dir()

    def make_root(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)


class FsspecFiles:
    """:class:`FileBackend` on an fsspec filesystem ``fs`` under the path ``root`` (object
    storage). Listings are never cached (another process may have committed since), a
    write is one PUT (an object appears whole or not at all)."""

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
        """One PUT."""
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
        """From ``LastModified`` (S3), else ``mtime`` / ``created``."""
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
