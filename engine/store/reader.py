"""Reading committed episodes: :class:`EpisodeInfo` (one row of
:meth:`~engine.store.store.DatasetStore.episodes`) and :class:`EpisodeReader` (lazy zarr
arrays of one attempt). Both are built from an attempt group's attrs (layout:
:mod:`engine.store.schema`); attributes an older writer did not record read as ``None``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import zarr

from .schema import (ACTION, OBJECT_POSES, PROPRIO, RGB, ROBOT_VISIBLE, scalar_metrics,
                     success_rate)

__all__ = ["EpisodeInfo", "EpisodeReader"]


def _robot_type(attrs: Mapping[str, Any]) -> str | None:
    value = attrs.get("robot_type")
    return value if isinstance(value, str) else None


def _column_names(attrs: Mapping[str, Any], key: str) -> list[str] | None:
    value = attrs.get(key)
    return [str(n) for n in value] if isinstance(value, list) else None


@dataclass(frozen=True)
class EpisodeInfo:
    """One committed episode as listed by :meth:`DatasetStore.episodes`.

    ``sr`` is the episode's success (1.0 / 0.0, or a rate in [0, 1]): ``metrics["sr"]`` if
    numeric, else ``metrics["success"]`` if boolean, else ``None``. ``metrics`` holds the
    scalar entries of the episode's metrics. ``committed_at`` is ISO-8601 UTC.
    ``robot_type`` and ``proprio_names`` / ``action_names`` (one name per column of
    ``obs/proprio`` / ``action``) are ``None`` when the writer did not give them.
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
    robot_type: str | None = None
    proprio_names: list[str] | None = None
    action_names: list[str] | None = None

    @classmethod
    def from_attempt(cls, episode_id: str, record: Mapping[str, Any],
                     attrs: Mapping[str, Any]) -> EpisodeInfo:
        """From a commit record and the group attrs of the attempt it names."""
        metrics = dict(attrs.get("metrics", {}))
        return cls(id=episode_id, source=str(attrs["source"]), task=str(attrs["task"]),
                   frames=int(record["frames"]), fps=float(attrs["fps"]),
                   sr=success_rate(metrics), attempt=str(record["attempt"]),
                   committed_at=str(record.get("committed_at", "")),
                   metrics=scalar_metrics(metrics), robot_type=_robot_type(attrs),
                   proprio_names=_column_names(attrs, "proprio_names"),
                   action_names=_column_names(attrs, "action_names"))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict."""
        return asdict(self)


class EpisodeReader:
    """Lazy view of one committed episode attempt. Arrays are zarr arrays (index them to
    read: ``reader.rgb[i]`` is frame i as uint8 [H,W,3]); ``robot_visible_mask`` is ``None``
    when the episode has none; ``robot_type`` / ``proprio_names`` / ``action_names`` are
    ``None`` when the writer did not give them."""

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
        self.robot_type: str | None = _robot_type(self.attrs)
        self.proprio_names: list[str] | None = _column_names(self.attrs, "proprio_names")
        self.action_names: list[str] | None = _column_names(self.attrs, "action_names")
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
