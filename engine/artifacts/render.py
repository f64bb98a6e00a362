"""The render stage's artifact (docs/visual.md, docs/formats.md).

* ``observation.npz`` — ``rgb`` [N,H,W,3] uint8: the robot observation frames
  õ_t = M ⊙ R + (1 − M) ⊙ Ī, lossless (zlib); what commit stores;
* ``observation.mp4`` — the same frames as an H.264 preview (lossy; never read back);
* ``removed.mp4`` — the human-removed video Ī_t (preview);
* ``states.npz`` — the simulator state per video frame (``qpos`` [N,nq]) and every scene
  object's pose ``T_world_obj`` [N,K,4,4] (``object_names`` [K], sorted);
* ``masks.npz`` — ``removal`` (dilated arm/hand mask) and ``robot`` (visible-robot mask),
  bit-packed [N,H,ceil(W/8)] with their ``*_shape``;
* ``render.json`` — summary (frames, resolution, timings, fps, warnings);
* ``side_by_side.mp4`` — human | removed | robot, labelled (``visual.preview``);
* every ``.mp4`` here is an H.264 yuv420p preview (``engine.episode.video.PreviewWriter``);
* with ground truth only: ``metrics.json``, ``real_robot.mp4`` and ``truth_masks.npz``
  (the true visible-robot and human masks).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from engine.errors import ArtifactError

from .files import load_json, load_npz, need, pack_masks, unpack_masks, write_json

__all__ = ["RenderArtifact"]


@dataclass
class RenderArtifact:
    """The robot observation of one episode: frames, the states drawn, the masks."""

    FRAMES: ClassVar[str] = "observation.npz"
    OBSERVATION: ClassVar[str] = "observation.mp4"
    REMOVED: ClassVar[str] = "removed.mp4"
    STATES: ClassVar[str] = "states.npz"
    MASKS: ClassVar[str] = "masks.npz"
    SUMMARY: ClassVar[str] = "render.json"
    SIDE_BY_SIDE: ClassVar[str] = "side_by_side.mp4"
    METRICS: ClassVar[str] = "metrics.json"
    REAL_ROBOT: ClassVar[str] = "real_robot.mp4"
    TRUTH_MASKS: ClassVar[str] = "truth_masks.npz"
    #: the files a reader may link to (previews and summaries), in display order
    PREVIEWS: ClassVar[tuple[str, ...]] = (SIDE_BY_SIDE, OBSERVATION, REMOVED, REAL_ROBOT,
                                           SUMMARY)

    frames: np.ndarray | None  # [N,H,W,3] uint8, the observation; None: read without
    states: np.ndarray  # [N,nq] simulator state per video frame
    object_names: list[str]  # [K] sorted
    T_world_obj: np.ndarray  # [N,K,4,4]
    removal_mask: np.ndarray  # [N,H,W] bool
    robot_mask: np.ndarray  # [N,H,W] bool, the visible robot
    summary: dict[str, Any]
    fps: float = 30.0
    removed: np.ndarray | None = None  # [N,H,W,3] uint8, written as a preview only
    metrics: dict[str, Any] | None = None  # metrics.json, when measured

    def write(self, out_dir: str | Path) -> dict[str, Any]:
        """Write the frames (lossless + preview), states, masks, summary (and metrics);
        returns the summary."""
        self.write_data(out_dir)
        return self.write_summary(out_dir)

    def write_data(self, out_dir: str | Path) -> None:
        """The arrays and videos alone (a writer that times itself writes the summary after,
        with :meth:`write_summary`)."""
        from engine.episode.video import write_preview

        if self.frames is None:
            raise ValueError("RenderArtifact.write: frames is None (read without frames)")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out / self.FRAMES, rgb=np.ascontiguousarray(self.frames, np.uint8))
        videos = [(self.OBSERVATION, self.frames)]
        if self.removed is not None:
            videos.append((self.REMOVED, self.removed))
        for name, frames in videos:
            write_preview(out / name, frames, self.fps)
        np.savez_compressed(out / self.STATES, qpos=self.states,
                            object_names=np.array(self.object_names),
                            T_world_obj=self.T_world_obj)
        np.savez_compressed(out / self.MASKS, **pack_masks(self.removal_mask, "removal"),
                            **pack_masks(self.robot_mask, "robot"))

    def write_summary(self, out_dir: str | Path) -> dict[str, Any]:
        """``render.json`` (and ``metrics.json`` when measured); returns the summary."""
        out = Path(out_dir)
        if self.metrics is not None:
            write_json(out / self.METRICS, self.metrics)
        write_json(out / self.SUMMARY, self.summary)
        return dict(self.summary)

    @classmethod
    def read(cls, folder: str | Path, *, frames: bool = True) -> RenderArtifact:
        """The render artifact in ``folder`` (``frames=False``: skip the frames). The
        previews are not read (``removed`` is None). Raises
        :class:`engine.errors.ArtifactError` naming the file."""
        d = Path(folder)
        st = load_npz(d / cls.STATES, "rendered states", "render")
        need(st, ("qpos", "object_names", "T_world_obj"), d / cls.STATES, "states.npz")
        mk = load_npz(d / cls.MASKS, "rendered masks", "render")
        need(mk, ("removal", "removal_shape", "robot", "robot_shape"), d / cls.MASKS,
             "masks.npz")
        summary = load_json(d / cls.SUMMARY, "render summary", "render")
        rgb = None
        if frames:
            z = load_npz(d / cls.FRAMES, "the lossless observation frames", "render")
            need(z, ("rgb",), d / cls.FRAMES, "observation.npz")
            rgb = z["rgb"]
            if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[-1] != 3:
                raise ArtifactError(f"{d / cls.FRAMES}: rgb is {rgb.dtype} "
                                    f"{list(rgb.shape)}, expected uint8 [N,H,W,3]")
        metrics = load_json(d / cls.METRICS, "render metrics", "render") \
            if (d / cls.METRICS).is_file() else None
        return cls(frames=rgb, states=st["qpos"],
                   object_names=[str(n) for n in st["object_names"]],
                   T_world_obj=st["T_world_obj"], removal_mask=unpack_masks(mk, "removal"),
                   robot_mask=unpack_masks(mk, "robot"), summary=summary,
                   fps=float(summary.get("video_fps", 30.0)), metrics=metrics)
