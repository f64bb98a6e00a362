"""Export store episodes as a Diffusion Policy ReplayBuffer: a zarr **format 2** group.

Layout (``ReplayBuffer.copy_from_path`` / ``create_from_path`` of Diffusion Policy read it;
docs/formats.md "Diffusion Policy export")::

    data/img            [N,H,W,3]   uint8    the robot observation video (obs/rgb), RGB
    data/state          [N,D]       float32  obs/proprio (robot joint positions, rad / m)
    data/action         [N,A]       float32  action (position targets applied at step t)
    data/object_poses   [N,K,4,4]   float64  T_world_obj per object (only when every
                                             episode names the same objects)
    meta/episode_ends   [E]         int64    cumulative frame counts: episode e is the rows
                                             episode_ends[e-1] .. episode_ends[e]-1
    (root attrs "egoengine": keys and their meaning, state_names, action_names,
     object_names, fps, robot_type, episode_ids, tasks, store, export_version)

Arrays concatenate the episodes in export order (sorted ids unless chosen). Compression:
Blosc (numcodecs, which every zarr 2 reader has): lz4 for the images (compresses about as
fast as the store decompresses; zstd took 3-4x longer to write), zstd for the small arrays;
image chunks hold whole frames, about 1 MiB each.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .common import EXPORT_VERSION, ProgressFn, prefetch, select_episodes, staged_output

__all__ = ["KEYS", "export_diffusion_policy"]

#: The data keys and what each holds (also written to the root attrs).
KEYS = {
    "img": "obs/rgb: robot observation video, uint8 RGB [N,H,W,3]",
    "state": "obs/proprio: robot joint positions q_t, float32 [N,D] (names: state_names)",
    "action": "action: joint position targets applied at step t, float32 [N,A] "
              "(names: action_names)",
    "object_poses": "object_poses: T_world_obj per object, float64 [N,K,4,4] (world frame, "
                    "metres; names: object_names); present only when all episodes share "
                    "their objects",
}
_IMG_CHUNK_BYTES = 1 << 20  # about this much raw image per chunk
_IMG_SPAN_BYTES = 16 << 20  # about this much read and written at once


def export_diffusion_policy(store: Any, out_zarr: str | os.PathLike[str],
                            episodes: Sequence[str] | None = None, *, overwrite: bool = False,
                            progress: ProgressFn | None = None) -> dict[str, Any]:
    """Write the ``episodes`` of ``store`` (``None``: all) as a Diffusion Policy replay
    buffer (zarr format 2) at ``out_zarr`` (layout: module docstring). ``out_zarr`` must be
    missing or empty unless ``overwrite``; it appears only when complete.
    ``progress(done, total, "diffusion-policy")`` counts frames. Returns a summary."""
    import numcodecs
    import zarr

    started = time.perf_counter()
    sel = select_episodes(store, episodes)
    readers = [sel.store.open_episode(i) for i in sel.ids]
    total = sel.total_frames
    h, w = sel.height, sel.width
    frames_per_chunk = max(1, min(total, _IMG_CHUNK_BYTES // (h * w * 3)))
    image_codec = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
    codec = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)
    with staged_output(out_zarr, overwrite=overwrite) as tmp:
        root = zarr.open_group(str(tmp), mode="w", zarr_format=2)
        data, meta = root.create_group("data"), root.create_group("meta")
        specs: dict[str, tuple[tuple[int, ...], Any, tuple[int, ...], Any]] = {
            "img": ((total, h, w, 3), np.uint8, (frames_per_chunk, h, w, 3), image_codec),
            "state": ((total, len(sel.proprio_names)), np.float32,
                      (min(total, 65536), len(sel.proprio_names)), codec),
            "action": ((total, len(sel.action_names)), np.float32,
                       (min(total, 65536), len(sel.action_names)), codec),
        }
        if sel.object_names:
            k = len(sel.object_names)
            specs["object_poses"] = ((total, k, 4, 4), np.float64, (min(total, 4096), k, 4, 4),
                                     codec)
        arrays = {name: data.create_array(name, shape=shape, dtype=dtype, chunks=chunks,
                                          compressors=comp, fill_value=0)
                  for name, (shape, dtype, chunks, comp) in specs.items()}
        ends = np.cumsum(np.asarray(sel.frames, dtype=np.int64))
        # the small arrays: gathered, then written once (no chunk rewritten per episode)
        arrays["state"][...] = np.concatenate([np.asarray(r.proprio[...], dtype=np.float32)
                                               for r in readers])
        arrays["action"][...] = np.concatenate([np.asarray(r.action[...], dtype=np.float32)
                                                for r in readers])
        if "object_poses" in arrays:
            arrays["object_poses"][...] = np.concatenate([np.asarray(r.object_poses[...])
                                                          for r in readers])
        # images: read ahead in a background thread, written in chunk-aligned spans of
        # several chunks (zarr writes a span's chunks concurrently; no chunk is rewritten)
        span = frames_per_chunk * max(1, _IMG_SPAN_BYTES // (frames_per_chunk * h * w * 3))
        blocks = prefetch(np.asarray(r.rgb[start:start + span])
                          for r in readers for start in range(0, r.frames, span))
        pending: list[np.ndarray] = []
        written = 0
        for block in blocks:
            pending.append(block)
            buffered = sum(len(p) for p in pending)
            cut = (buffered // span) * span if written + buffered < total else buffered
            if cut:
                joined = np.concatenate(pending) if len(pending) > 1 else pending[0]
                arrays["img"][written:written + cut] = joined[:cut]
                written += cut
                pending = [joined[cut:]] if cut < buffered else []
                if progress is not None:
                    progress(written, total, "diffusion-policy")
        meta.create_array("episode_ends", shape=ends.shape, dtype=np.int64,
                          chunks=ends.shape, compressors=None, fill_value=0)[...] = ends
        root.attrs["egoengine"] = {
            "format": "diffusion-policy-replay-buffer", "export_version": EXPORT_VERSION,
            "keys": {k: v for k, v in KEYS.items() if k in arrays},
            "episode_ends": "meta/episode_ends: int64 [E], cumulative frame counts",
            "state_names": sel.proprio_names, "action_names": sel.action_names,
            "object_names": sel.object_names, "fps": sel.fps, "robot_type": sel.robot_type,
            "episode_ids": sel.ids, "episodes": sel.attempts,
            "tasks": [r.task for r in readers], "store": str(sel.store.root),
        }
    return {"format": "diffusion-policy", "out": str(Path(out_zarr)), "episodes": len(readers),
            "frames": total, "keys": sorted(arrays), "seconds":
            round(time.perf_counter() - started, 3)}
