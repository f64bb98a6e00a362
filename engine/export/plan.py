"""One export as a pure function of (selected episodes' content, options, code version): its
cache key, the dispatch to the exporter, and the check that an output is the one a key made.

Key (``stage_key("export", EXPORT_VERSION, inputs, config)``): ``inputs`` maps
``episode:<id>`` to the committed attempt (a write attempt is immutable, so the attempt id
addresses the episode's content, as in the train flow's key); ``config`` holds the format,
the episode order, the resolved output path and the format's options (repo_id, video
settings). The output path is part of the key because the export *is* the files at that
path: the same episodes exported elsewhere are another export.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.store.hashing import stage_key

from .common import EXPORT_VERSION, ExportError, ProgressFn, select_episodes

__all__ = ["FORMATS", "STAGE", "ExportPlan", "output_matches", "plan_export", "read_export_record",
           "run_export"]

STAGE = "export"
#: The export formats by CLI / flow name.
FORMATS = ("lerobot", "diffusion-policy")


@dataclass(frozen=True)
class ExportPlan:
    """What one export will write (:func:`plan_export`)."""

    key: str
    format: str
    store: str
    out: str
    episodes: list[str]
    attempts: dict[str, str]
    frames: int
    options: dict[str, Any] = field(default_factory=dict)


def plan_export(store: Any, format: str, out: str | os.PathLike[str],
                episodes: Sequence[str] | None = None, *, repo_id: str | None = None,
                crf: int = 18, preset: str = "ultrafast") -> ExportPlan:
    """Select the episodes and compute the key (module docstring). Raises
    :class:`ExportError` for an unknown format, a bad store or unknown episodes."""
    if format not in FORMATS:
        raise ExportError(f"format: {format!r} is not one of {', '.join(FORMATS)}")
    sel = select_episodes(store, episodes)
    options: dict[str, Any] = {}
    if format == "lerobot":
        from .video import VideoOptions

        try:
            video = VideoOptions(crf=int(crf), preset=preset)
        except ValueError as e:
            raise ExportError(str(e)) from None
        options = {"repo_id": repo_id, "video": video.to_dict()}
    resolved = str(Path(out).absolute().resolve())
    inputs = {f"episode:{i}": sel.attempts[i] for i in sel.ids}
    key = stage_key(STAGE, EXPORT_VERSION, inputs, {"format": format, "order": sel.ids,
                                                    "out": resolved, **options})
    return ExportPlan(key=key, format=format, store=str(sel.store.root), out=resolved,
                      episodes=sel.ids, attempts=dict(sel.attempts),
                      frames=sel.total_frames, options=options)


def run_export(plan: ExportPlan, *, overwrite: bool = False,
               progress: ProgressFn | None = None) -> dict[str, Any]:
    """Write the export ``plan`` describes; returns the exporter's summary plus ``key``."""
    if plan.format == "lerobot":
        from .lerobot import export_lerobot
        from .video import VideoOptions

        video = VideoOptions(crf=int(plan.options["video"]["crf"]),
                             preset=str(plan.options["video"]["preset"]))
        summary = export_lerobot(plan.store, plan.out, repo_id=plan.options.get("repo_id"),
                                 episodes=plan.episodes, overwrite=overwrite, video=video,
                                 progress=progress)
    else:
        from .diffusion_policy import export_diffusion_policy

        summary = export_diffusion_policy(plan.store, plan.out, episodes=plan.episodes,
                                          overwrite=overwrite, progress=progress)
    return {**summary, "key": plan.key}


def read_export_record(out: str | os.PathLike[str]) -> dict[str, Any] | None:
    """What an export wrote about itself at ``out`` (LeRobot: meta/egoengine.json;
    Diffusion Policy: the root attrs ``egoengine``), or ``None`` when there is none."""
    path = Path(out)
    for record_file, pick in ((path / "meta" / "egoengine.json", lambda d: d),
                              (path / ".zattrs", lambda d: d.get("egoengine"))):
        try:
            data = json.loads(record_file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue
        record = pick(data) if isinstance(data, dict) else None
        if isinstance(record, dict):
            return record
    return None


def output_matches(plan: ExportPlan) -> bool:
    """Whether ``plan.out`` holds this plan's export (same format, code version, episodes
    and attempts, in order): a cached result is only trusted while this holds."""
    record = read_export_record(plan.out)
    if record is None:
        return False
    fmt = "lerobot" if record.get("format") == "lerobot" else (
        "diffusion-policy" if record.get("format") == "diffusion-policy-replay-buffer" else None)
    same = (fmt == plan.format and record.get("export_version") == EXPORT_VERSION
            and record.get("episode_ids") == plan.episodes
            and record.get("episodes") == plan.attempts)
    if same and plan.format == "lerobot":
        same = record.get("video") == plan.options["video"]
    return bool(same)
