"""The twin stage's artifact (docs/twin.md, docs/formats.md).

``twin.npz``: ``object_poses/<name>`` [N,4,4] ``T_world_obj``, ``object_visible/<name>`` [N]
bool, ``object_confidence/<name>`` [N] float32 in [0, 1] (twin version 3+; 1 for given
poses), ``hand_masks`` (bit-packed [N,H,ceil(W/8)]) with ``hand_masks_shape`` [3],
``T_sim_world`` [4,4], ``table_height_m`` [] (world frame, metres). ``twin.json``: summary.
``twin_depth.npz`` (only when the twin estimated its depth, ``depth_source`` not
``given``): ``depth_mm`` uint16 [N,H,W] z-depth of the left camera in millimetres, 0 =
invalid — the depth the twin ran on, which human removal reads instead of the episode's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .files import load_json, load_npz, need, pack_masks, unpack_masks, write_json

__all__ = ["TwinArtifact"]

_POSES, _VISIBLE, _CONF = "object_poses/", "object_visible/", "object_confidence/"


@dataclass
class TwinArtifact:
    """The digital twin of one episode: object tracks, arm/hand masks, alignment."""

    NPZ: ClassVar[str] = "twin.npz"
    SUMMARY: ClassVar[str] = "twin.json"
    DEPTH_NPZ: ClassVar[str] = "twin_depth.npz"

    object_poses: dict[str, np.ndarray]  # name -> T_world_obj [N,4,4] float64
    object_visible: dict[str, np.ndarray]  # name -> [N] bool
    hand_masks: np.ndarray | None  # [N,H,W] bool; None when read without them
    T_sim_world: np.ndarray  # [4,4]
    table_height_m: float
    summary: dict[str, Any]
    depth_mm: np.ndarray | None = None  # [N,H,W] uint16 mm, estimated depth; or None
    # name -> [N] float32 per-frame pose confidence in [0, 1]; empty for artifacts written
    # before twin version 3 (read as: every frame confident)
    object_confidence: dict[str, np.ndarray] = field(default_factory=dict)

    def depth_m(self) -> np.ndarray | None:
        """The estimated depth as float32 [N,H,W] metres (0 = invalid), or None."""
        return None if self.depth_mm is None else self.depth_mm.astype(np.float32) * 1e-3

    def write(self, out_dir: str | Path) -> dict[str, Any]:
        """Write ``twin.npz`` + ``twin.json``; returns the summary."""
        if self.hand_masks is None:
            raise ValueError("TwinArtifact.write: hand_masks is None (read without masks)")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        arrays = {f"{_POSES}{n}": p for n, p in self.object_poses.items()}
        arrays.update({f"{_VISIBLE}{n}": v for n, v in self.object_visible.items()})
        arrays.update({f"{_CONF}{n}": np.asarray(c, np.float32)
                       for n, c in self.object_confidence.items()})
        arrays.update(pack_masks(self.hand_masks, "hand_masks"))
        arrays["T_sim_world"] = np.asarray(self.T_sim_world, np.float64)
        arrays["table_height_m"] = np.array(float(self.table_height_m))
        np.savez_compressed(out / self.NPZ, **arrays)
        if self.depth_mm is not None:
            np.savez_compressed(out / self.DEPTH_NPZ,
                                depth_mm=np.asarray(self.depth_mm, np.uint16))
        else:
            (out / self.DEPTH_NPZ).unlink(missing_ok=True)
        write_json(out / self.SUMMARY, self.summary)
        return dict(self.summary)

    @classmethod
    def read(cls, folder: str | Path, *, hand_masks: bool = True,
             depth: bool = False) -> TwinArtifact:
        """The twin artifact in ``folder`` (``hand_masks=False``: skip unpacking the masks;
        ``depth=True``: also load ``twin_depth.npz`` when present). Raises
        :class:`engine.errors.ArtifactError` naming the file."""
        d = Path(folder)
        z = load_npz(d / cls.NPZ, "twin artifact", "twin")
        need(z, ("T_sim_world", "table_height_m", "hand_masks", "hand_masks_shape"),
             d / cls.NPZ, "twin.npz")
        depth_mm = None
        if depth and (d / cls.DEPTH_NPZ).is_file():
            zd = load_npz(d / cls.DEPTH_NPZ, "twin depth", "twin")
            need(zd, ("depth_mm",), d / cls.DEPTH_NPZ, "twin depth file")
            depth_mm = zd["depth_mm"]
        summary = load_json(d / cls.SUMMARY, "twin summary", "twin") \
            if (d / cls.SUMMARY).is_file() else {}
        return cls(
            object_poses={k[len(_POSES):]: v for k, v in z.items() if k.startswith(_POSES)},
            object_visible={k[len(_VISIBLE):]: v for k, v in z.items()
                            if k.startswith(_VISIBLE)},
            object_confidence={k[len(_CONF):]: v for k, v in z.items() if k.startswith(_CONF)},
            hand_masks=unpack_masks(z, "hand_masks") if hand_masks else None,
            T_sim_world=z["T_sim_world"], table_height_m=float(z["table_height_m"]),
            summary=summary, depth_mm=depth_mm)
