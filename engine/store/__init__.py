"""The dataset store (Zarr v3), stage artifacts and content hashing.

``engine.store.hashing`` (numpy only) is imported eagerly; ``ArtifactStore``, the store
classes (zarr) and ``StoreFrameDataset`` (torch) load on first access. See docs/formats.md
("Stage artifacts", "Dataset store").
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from .hashing import (canonical_json, hash_array, hash_bytes, hash_file, hash_json, hash_tree,
                      stage_key, to_jsonable)

_LAZY = {
    "ArtifactStore": "artifacts",
    "DatasetStore": "store", "EpisodeInfo": "reader", "EpisodeNotFoundError": "store",
    "EpisodeReader": "reader", "StoreError": "store", "FrameIndex": "frame_index",
    "StoreFrameDataset": "torch_dataset",
}

__all__ = ["canonical_json", "hash_array", "hash_bytes", "hash_file", "hash_json", "hash_tree",
           "stage_key", "to_jsonable", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'engine.store' has no attribute {name!r}")
    return getattr(import_module(f".{module}", __name__), name)
