"""A torch ``Dataset`` of single frames (optionally with action chunks) from a store.

Imports torch; ``engine.store`` itself does not, and only loads this module when
``StoreFrameDataset`` is asked for.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from torch.utils.data import Dataset

from .frame_index import FrameIndex
from .store import DatasetStore

__all__ = ["StoreFrameDataset"]


class StoreFrameDataset(Dataset[dict[str, torch.Tensor]]):
    """Frames of a store's committed episodes, in :class:`FrameIndex` order.

    Item: ``rgb`` uint8 [H,W,3] (HWC, as stored), ``proprio`` float32 [D], ``action``
    float32 [A] — or [horizon,A] with ``action_is_pad`` bool [horizon] when ``horizon`` is
    set (the chunk ``action[t:t+horizon]``, padded with the episode's last action) — and
    ``episode_index`` / ``t`` int64 scalars.
    """

    def __init__(self, source: FrameIndex | DatasetStore | str | os.PathLike[str], *,
                 horizon: int | None = None, episode_ids: Sequence[str] | None = None) -> None:
        if horizon is not None and horizon < 1:
            raise ValueError(f"horizon: must be >= 1, got {horizon}")
        self.index = source if isinstance(source, FrameIndex) else FrameIndex(
            source, episode_ids)
        self.horizon = horizon

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        item = self.index.get(index, self.horizon)
        return {k: torch.from_numpy(v) if v.ndim else torch.tensor(v)
                for k, v in item.items()}
