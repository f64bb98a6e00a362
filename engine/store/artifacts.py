"""Content-addressed stage artifacts: what each pipeline stage wrote, addressed by its key.

Layout under the store root (the same root as the dataset store)::

    artifacts/<stage>/<key>/            one committed artifact (key = the stage's cache key)
        <the stage's files>             any layout the stage chooses (arrays in npz/zarr, JSON)
        manifest.json                   written last: what the artifact is (below)
    artifacts/<stage>/.tmp-<key16>-<hex>/   a writer at work, or one that crashed
    artifacts/<stage>/.work-<key>/      resumable scratch state of ``key`` (solver chunks)

Manifest (small JSON, this is what Prefect tasks return)::

    {"stage", "key", "stage_version", "inputs": {name: hash}, "config_hash",
     "files": {relpath: sha256}, "summary": {...}, "created_at"}

Commit protocol (:meth:`ArtifactStore.open_dir`): the stage writes into a fresh hidden temp
folder beside the final one; on success every file is hashed (and fsynced), ``manifest.json``
is written last inside the temp folder (temp file, fsync, ``os.replace``), and the folder is
renamed to ``<key>`` in one ``rename`` (atomic on a POSIX filesystem; it fails when the target
exists). So ``<key>/`` either does not exist or is complete: a crash or an exception leaves
only the temp folder (removed at once on an exception, by :meth:`ArtifactStore.clean` after a
kill). Two writers of the same key both write their own temp folder; the first rename wins and
the other's result is discarded. :meth:`ArtifactStore.lookup` trusts only a parseable manifest
naming the right stage and key, which is also the rule an object-storage variant would use
(files first, manifest PUT last).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .backends import fsync_dir, write_file_atomic
from .hashing import to_jsonable

__all__ = ["ARTIFACTS_DIR", "DEFAULT_CLEAN_GRACE_S", "MANIFEST", "ArtifactDir", "ArtifactStore"]

ARTIFACTS_DIR = "artifacts"
MANIFEST = "manifest.json"
_TMP_PREFIX = ".tmp-"
_STAGE_RE = re.compile(r"[a-z][a-z0-9_]{0,63}")
_KEY_RE = re.compile(r"[0-9a-f]{64}")
_BLOCK = 1 << 20
#: Temp folders younger than this (seconds) are never removed by :meth:`ArtifactStore.clean`.
DEFAULT_CLEAN_GRACE_S = 3600.0


@dataclass
class ArtifactDir:
    """Handle yielded by :meth:`ArtifactStore.open_dir`: write files under ``path`` and put
    the summary numbers into ``summary``; after the ``with`` block ``manifest`` holds the
    committed manifest (the other writer's, when a concurrent writer of the key won)."""

    path: Path
    summary: dict[str, Any] = field(default_factory=dict)
    manifest: dict[str, Any] | None = None


class ArtifactStore:
    """Stage artifacts under ``root/artifacts/<stage>/<key>/`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.base = self.root / ARTIFACTS_DIR

    def __repr__(self) -> str:
        return f"ArtifactStore({str(self.root)!r})"

    def path(self, stage: str, key: str) -> Path:
        """Folder of the artifact ``(stage, key)`` (it may not exist)."""
        return self.base / _check_stage(stage) / _check_key(key)

    def work_dir(self, stage: str, key: str) -> Path:
        """Scratch folder of a stage at work on ``key`` (``<stage>/.work-<key>``; not
        created): state that must survive a killed run so the next run of the same key
        resumes (the solver's chunk checkpoints); the stage removes it when done."""
        return self.base / _check_stage(stage) / f".work-{_check_key(key)}"

    def dir_of(self, manifest: Mapping[str, Any]) -> Path:
        """Folder of the artifact a manifest describes."""
        return self.path(manifest["stage"], manifest["key"])

    def lookup(self, stage: str, key: str) -> dict[str, Any] | None:
        """The manifest of the committed artifact ``(stage, key)``, or ``None``."""
        try:
            manifest = json.loads((self.path(stage, key) / MANIFEST).read_bytes())
        except (FileNotFoundError, NotADirectoryError, UnicodeDecodeError,
                json.JSONDecodeError):
            return None
        if not isinstance(manifest, dict) or manifest.get("stage") != stage \
                or manifest.get("key") != key:
            return None
        return manifest

    @contextmanager
    def open_dir(self, stage: str, key: str, *, stage_version: str,
                 inputs: Mapping[str, str], config_hash: str) -> Iterator[ArtifactDir]:
        """Write the artifact ``(stage, key)``: yields an :class:`ArtifactDir` on a fresh temp
        folder; on a clean exit the folder is committed (manifest last, one rename), on an
        exception it is deleted and nothing becomes visible."""
        final = self.path(stage, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.parent / f"{_TMP_PREFIX}{key[:16]}-{uuid.uuid4().hex}"
        tmp.mkdir()
        handle = ArtifactDir(path=tmp)
        try:
            yield handle
            manifest = {
                "stage": stage, "key": key, "stage_version": stage_version,
                "inputs": dict(inputs), "config_hash": config_hash,
                "files": _hash_and_sync(tmp), "summary": to_jsonable(handle.summary),
                "created_at": datetime.now(UTC).isoformat(timespec="milliseconds"),
            }
            text = json.dumps(to_jsonable(manifest), indent=2, sort_keys=True, allow_nan=False)
            write_file_atomic(tmp / MANIFEST, (text + "\n").encode("utf-8"))
            handle.manifest = self._move_into_place(tmp, final, manifest)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)

    def _move_into_place(self, tmp: Path, final: Path,
                         manifest: dict[str, Any]) -> dict[str, Any]:
        """Rename ``tmp`` to ``final``; when another writer got there first, keep theirs."""
        for _ in range(2):
            try:
                os.rename(tmp, final)
            except OSError as e:
                if e.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
                winner = self.lookup(manifest["stage"], manifest["key"])
                if winner is not None:
                    return winner  # first complete wins; ours is deleted by the caller
                # a folder without a valid manifest (damaged by hand): set it aside, retry
                os.rename(final, final.parent / f"{_TMP_PREFIX}{final.name[:16]}-"
                          f"damaged-{uuid.uuid4().hex}")
                continue
            fsync_dir(final.parent)
            return manifest
        raise OSError(f"{final}: could not move the artifact into place")

    def clean(self, grace_s: float = DEFAULT_CLEAN_GRACE_S) -> list[Path]:
        """Delete temp folders (killed or damaged writers) older than ``grace_s`` seconds;
        returns them."""
        removed: list[Path] = []
        now = time.time()
        for stage_dir in sorted(self.base.glob("*")):
            for tmp in sorted(stage_dir.glob(f"{_TMP_PREFIX}*")):
                try:
                    age = now - tmp.stat().st_mtime
                except FileNotFoundError:
                    continue
                if age >= grace_s:
                    shutil.rmtree(tmp, ignore_errors=True)
                    removed.append(tmp)
        return removed


# ---------------------------------------------------------------------------- helpers
def _check_stage(stage: str) -> str:
    if not isinstance(stage, str) or not _STAGE_RE.fullmatch(stage):
        raise ValueError(f"stage: {stage!r} is not a stage name (a-z, 0-9, _; starting "
                         "with a letter)")
    return stage


def _check_key(key: str) -> str:
    if not isinstance(key, str) or not _KEY_RE.fullmatch(key):
        raise ValueError(f"key: {key!r} is not a stage key (64 lowercase hex digits)")
    return key


def _hash_and_sync(folder: Path) -> dict[str, str]:
    """``{relpath: sha256}`` of every file under ``folder``, each fsynced on the way (so a
    manifest never describes data still only in the page cache). Symlinks are refused."""
    files: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames.sort()
        for name in sorted(filenames):
            path = Path(dirpath) / name
            rel = path.relative_to(folder).as_posix()
            if path.is_symlink():
                raise ValueError(f"{rel}: symlinks are not allowed in an artifact")
            if rel == MANIFEST:
                raise ValueError(f"{MANIFEST}: reserved for the artifact store")
            h = hashlib.sha256()
            with open(path, "rb") as f:
                while block := f.read(_BLOCK):
                    h.update(block)
                os.fsync(f.fileno())
            files[rel] = h.hexdigest()
    return files
