"""Content hashing and the stage cache-key scheme.

Every digest is a lowercase sha256 hex string (64 characters) of *content only*: the same
bytes at another path, on another machine, or written at another time hash the same.

- :func:`hash_bytes` / :func:`hash_file`: sha256 of raw bytes (files are streamed in 1 MiB
  blocks, never read whole).
- :func:`hash_array`: sha256 over a numpy array's dtype, shape and C-order bytes.
- :func:`hash_tree`: a folder (e.g. an episode folder). The digest is
  ``hash_json({"format": "egoengine-tree-v1", "files": [[relpath, hash_file], ...]})`` with
  the files sorted by their POSIX path relative to the folder. The folder's own name, file
  times and permissions, and empty folders do not count. Top-level entries named in
  ``ignore`` (default ``gt/`` and ``preview/``: ground truth and previews never feed the
  pipeline) and partial / temporary files at any depth (see :func:`is_temp_name`) are left out.
- :func:`canonical_json` / :func:`hash_json`: JSON with sorted keys, no whitespace, ASCII
  only, no NaN/inf; numpy scalars and arrays become plain numbers and nested lists, tuples
  become lists, paths become POSIX strings, pydantic models their ``model_dump(mode="json")``.
  For a config section ``hash_json(dump_config(section)) == config_hash(section)``.

**Cache keys.** A pipeline stage is a pure function of (its input artifacts' content hashes,
its config section, its code version). Its key is::

    stage_key(stage, stage_version, input_hashes, config) = hash_json({
        "scheme": "egoengine-stage-v1", "stage": stage, "stage_version": stage_version,
        "inputs": {name: content_hash, ...}, "config": config})

``stage_version`` is bumped by hand whenever the stage's code changes its output (Prefect's
``TASK_SOURCE`` only sees the task wrapper's own source, not the engine code it calls).
``inputs`` names each input artifact (``"episode"``, ``"twin"``, ...) with its content hash:
an upstream stage's output hash, or :func:`hash_tree` of an input episode folder. Changing
any of the four changes the key; nothing else (paths, times, hosts) enters it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path, PurePath
from typing import Any

import numpy as np

__all__ = ["DEFAULT_TREE_IGNORE", "canonical_json", "hash_array", "hash_bytes", "hash_file",
           "hash_json", "hash_tree", "is_temp_name", "stage_key", "to_jsonable"]

_BLOCK = 1 << 20  # bytes read per step when streaming a file
#: Top-level subfolders that :func:`hash_tree` leaves out by default.
DEFAULT_TREE_IGNORE: tuple[str, ...] = ("preview", "gt")
_TREE_FORMAT = "egoengine-tree-v1"
_STAGE_SCHEME = "egoengine-stage-v1"


def hash_bytes(data: bytes | bytearray | memoryview) -> str:
    """sha256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


def hash_file(path: str | os.PathLike[str]) -> str:
    """sha256 hex digest of a file's content, streamed (the path itself does not count)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            h.update(block)
    return h.hexdigest()


def hash_array(array: np.ndarray) -> str:
    """sha256 hex digest of an array's dtype (``dtype.str``), shape and C-order bytes."""
    a = np.asarray(array)
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}|{list(a.shape)}|".encode())
    if a.size:
        h.update(np.ascontiguousarray(a).reshape(-1).view(np.uint8).data)
    return h.hexdigest()


def is_temp_name(name: str) -> bool:
    """Whether a file or folder name marks partial or temporary output that content hashes
    skip: ``*.partial``, ``*.partial-<pid>`` (episode writer), ``*.tmp``, ``*~``,
    ``.tmp*`` and ``.egoengine-*`` (write probes)."""
    return (name.endswith((".partial", ".tmp", "~")) or ".partial-" in name
            or name.startswith((".tmp", ".egoengine-")))


def _tree_files(root: Path, ignore: Iterable[str]) -> list[str]:
    """Relative POSIX paths of the files under ``root`` that :func:`hash_tree` covers,
    sorted. Local-filesystem helper (``os.walk``; directory symlinks are not followed)."""
    skip_top = set(ignore)
    out: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root)
        top = rel_dir == Path(".")
        dirnames[:] = [d for d in dirnames
                       if not is_temp_name(d) and not (top and d in skip_top)]
        for name in filenames:
            if is_temp_name(name) or (top and name in skip_top):
                continue
            out.append((rel_dir / name).as_posix())
    return sorted(out)


def hash_tree(folder: str | os.PathLike[str],
              ignore: Iterable[str] = DEFAULT_TREE_IGNORE) -> str:
    """Deterministic content hash of a folder: relative paths + file content hashes,
    leaving out the top-level entries in ``ignore`` and partial/temporary files.

    Raises ``NotADirectoryError`` when ``folder`` is not a folder.
    """
    root = Path(folder)
    if not root.is_dir():
        raise NotADirectoryError(f"{root}: not a folder, cannot hash it as a tree")
    files = [[rel, hash_file(root / rel)] for rel in _tree_files(root, ignore)]
    return hash_json({"format": _TREE_FORMAT, "files": files})


def to_jsonable(obj: Any, _where: str = "$") -> Any:
    """``obj`` as plain JSON values (dict with str keys, list, str, int, float, bool, None).

    Converts numpy scalars/arrays, tuples, paths and pydantic models (``model_dump``).
    Raises ``TypeError`` for anything else (sets, bytes, non-str keys) and ``ValueError`` for
    NaN/inf, naming where in ``obj`` (``$.a[0]``) the value sits.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        if not math.isfinite(value):
            raise ValueError(f"{_where}: {value} is not allowed in canonical JSON")
        return value
    if isinstance(obj, np.str_):
        return str(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"{_where}: numpy array of dtype {obj.dtype} is not JSON-able")
        return to_jsonable(obj.tolist(), _where)
    if isinstance(obj, PurePath):
        return obj.as_posix()
    if isinstance(obj, Mapping):
        out: dict[str, Any] = {}
        for key, value in obj.items():
            if isinstance(key, np.str_):
                key = str(key)
            if not isinstance(key, str):
                raise TypeError(f"{_where}: key {key!r} is not a string")
            out[key] = to_jsonable(value, f"{_where}.{key}")
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{_where}[{i}]") for i, v in enumerate(obj)]
    dump = getattr(obj, "model_dump", None)
    if callable(dump):  # a pydantic model (duck-typed: no pydantic import here)
        return to_jsonable(dump(mode="json"), _where)
    raise TypeError(f"{_where}: {type(obj).__name__} is not JSON-able")


def canonical_json(obj: Any) -> str:
    """Canonical JSON text of ``obj``: sorted keys, no whitespace, ASCII, no NaN."""
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"),
                      ensure_ascii=True, allow_nan=False)


def hash_json(obj: Any) -> str:
    """sha256 hex digest of :func:`canonical_json` of ``obj``."""
    return hash_bytes(canonical_json(obj).encode("ascii"))


def stage_key(stage: str, stage_version: str, input_hashes: Mapping[str, str],
              config: Mapping[str, Any]) -> str:
    """Cache key of one run of a stage (see the module docstring for the scheme)."""
    if not isinstance(stage, str) or not stage:
        raise ValueError(f"stage must be a non-empty string, got {stage!r}")
    if not isinstance(stage_version, str) or not stage_version:
        raise ValueError(f"stage_version must be a non-empty string, got {stage_version!r}")
    for name, digest in input_hashes.items():
        if not isinstance(name, str) or not isinstance(digest, str) or not digest:
            raise ValueError(f"input_hashes must map names to hash strings, got "
                             f"{name!r}: {digest!r}")
    return hash_json({"scheme": _STAGE_SCHEME, "stage": stage, "stage_version": stage_version,
                      "inputs": dict(input_hashes), "config": config})
