"""The dataset store's layout and the validation of an episode before it is written.

Names of the layout (format name and version, top-level keys, array paths inside an
attempt group, the optional episode attributes) live here, with
:func:`validate_episode_inputs`, which checks every argument of
:meth:`~engine.store.store.DatasetStore.write_episode` and returns the normalised
:class:`_Episode`. Layout and commit protocol: :mod:`engine.store.store` and
docs/formats.md ("Dataset store").
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .hashing import to_jsonable

__all__ = ["ACTION", "ATTEMPTS_DIR", "ATTEMPT_RE", "COMMITS_DIR", "FORMAT", "ID_RE",
           "OBJECT_POSES", "OPTIONAL_ATTRS", "PROPRIO", "RGB", "ROBOT_VISIBLE", "STORE_FILE",
           "VERSION", "check_episode_id", "scalar_metrics", "success_rate",
           "validate_episode_inputs"]

FORMAT = "egoengine-store"
#: Store format version (store.json, commit records, attempt attrs). Optional attributes
#: that old readers ignore and new readers default to ``None`` do not bump it.
VERSION = 1
STORE_FILE = "store.json"
ATTEMPTS_DIR = "attempts"
COMMITS_DIR = "commits"

# Array paths inside an attempt group.
RGB, PROPRIO, ACTION, OBJECT_POSES, ROBOT_VISIBLE = (
    "obs/rgb", "obs/proprio", "action", "object_poses", "masks/robot_visible")

#: Episode attributes written only when given (as LeRobot's info.json records them:
#: ``robot_type``, and one name per column of ``obs/proprio`` / ``action``). Attempts
#: written without them, or before they existed, read as ``None``.
OPTIONAL_ATTRS = ("robot_type", "proprio_names", "action_names")

ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,199}")
ATTEMPT_RE = re.compile(r"[0-9a-f]{32}")
_POSE_ATOL = 1e-6  # last row of a pose must be [0, 0, 0, 1] within this
_ROT_ATOL = 1e-4  # |R^T R - I|_inf bound, as in the episode format


@dataclass(frozen=True)
class _Episode:
    """Validated, normalised inputs of one episode (``None``: optional and not given)."""

    rgb: np.ndarray
    proprio: np.ndarray
    action: np.ndarray
    object_poses: np.ndarray
    object_names: list[str]
    robot_visible_mask: np.ndarray | None
    fps: float
    source: str
    task: str
    metrics: dict[str, Any]
    provenance: dict[str, Any]
    robot_type: str | None = None
    proprio_names: list[str] | None = None
    action_names: list[str] | None = None

    @property
    def frames(self) -> int:
        return int(self.rgb.shape[0])

    def optional_attrs(self) -> dict[str, Any]:
        """The :data:`OPTIONAL_ATTRS` that were given, for the attempt's group attrs."""
        return {k: v for k in OPTIONAL_ATTRS if (v := getattr(self, k)) is not None}


def check_episode_id(episode_id: Any) -> str:
    """``episode_id`` if it is a valid id, else ``ValueError``."""
    if not isinstance(episode_id, str) or not ID_RE.fullmatch(episode_id):
        raise ValueError(f"episode_id: {episode_id!r} is not a valid id (1-200 characters "
                         "of A-Z a-z 0-9 _ . -, starting with a letter or digit)")
    return episode_id


def _describe(a: np.ndarray) -> str:
    return f"{a.dtype} array of shape {tuple(a.shape)}"


def _array(name: str, value: Any, ndim: int, layout: str) -> np.ndarray:
    """``value`` as a numpy array with ``ndim`` dimensions (ValueError naming ``name``)."""
    try:
        a = np.asarray(value)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{name}: not an array ({e})") from None
    if a.ndim != ndim:
        raise ValueError(f"{name}: expected {layout}, got {_describe(a)}")
    return a


def _check_float(name: str, a: np.ndarray, layout: str, dtype: type) -> np.ndarray:
    """Float array cast to ``dtype``, finite (ValueError naming ``name``)."""
    if a.dtype.kind != "f":
        raise ValueError(f"{name}: expected a float array {layout}, got {_describe(a)}")
    out = a.astype(dtype, copy=False)
    bad = ~np.isfinite(out.reshape(out.shape[0], -1)).all(axis=1)
    if bad.any():
        frames = np.flatnonzero(bad)
        raise ValueError(f"{name}: NaN or inf in {frames.size} frame(s), first at frame "
                         f"{int(frames[0])}")
    return out


def _names(name: str, value: Any, count: int, of: str) -> list[str]:
    """``value`` as a list of ``count`` distinct non-empty strings, one per ``of``
    (ValueError naming ``name`` and the numbers)."""
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ValueError(f"{name}: expected a list of names, got {type(value).__name__}")
    names = list(value)
    if len(names) != count:
        raise ValueError(f"{name}: {len(names)} names for {count} {of}")
    bad = [n for n in names if not isinstance(n, str) or not n]
    if bad:
        raise ValueError(f"{name}: names must be non-empty strings, got {bad[0]!r} in {names}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"{name}: names must be distinct, {duplicates} repeated in {names}")
    return names


def _jsonable(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{name}: expected a dict, got {type(value).__name__}")
    try:
        return to_jsonable(value, name)
    except (TypeError, ValueError) as e:
        raise ValueError(str(e)) from None


def success_rate(metrics: Mapping[str, Any]) -> float | None:
    """``metrics["sr"]`` if numeric, else 1.0 / 0.0 from a boolean ``metrics["success"]``,
    else ``None``."""
    sr = metrics.get("sr")
    if isinstance(sr, (int, float)) and not isinstance(sr, bool):
        return float(sr)
    success = metrics.get("success")
    if isinstance(success, bool):
        return 1.0 if success else 0.0
    return None


def scalar_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``metrics`` that are ``None``, bool, int, float or str."""
    return {k: v for k, v in metrics.items()
            if v is None or isinstance(v, (bool, int, float, str))}


def validate_episode_inputs(*, rgb: Any, proprio: Any, action: Any, object_poses: Any,
                            object_names: Sequence[str], robot_visible_mask: Any = None,
                            fps: Any, source: Any, task: Any, metrics: Any,
                            provenance: Any, robot_type: Any = None,
                            proprio_names: Any = None, action_names: Any = None
                            ) -> _Episode:
    """Check the arguments of :meth:`DatasetStore.write_episode`; raises ``ValueError``
    naming the first bad argument."""
    rgb_a = _array("rgb", rgb, 4, "uint8 [T,H,W,3]")
    if rgb_a.dtype != np.uint8 or rgb_a.shape[3] != 3:
        raise ValueError(f"rgb: expected uint8 [T,H,W,3], got {_describe(rgb_a)}")
    frames, height, width = (int(x) for x in rgb_a.shape[:3])
    if frames < 1 or height < 1 or width < 1:
        raise ValueError(f"rgb: needs at least one frame of at least 1x1 pixels, got "
                         f"{_describe(rgb_a)}")

    def same_length(name: str, a: np.ndarray) -> None:
        if a.shape[0] != frames:
            raise ValueError(f"{name}: has {a.shape[0]} frames but rgb has {frames} "
                             "(every per-frame array needs the same T)")

    arrays: dict[str, np.ndarray] = {}
    for name, value in (("proprio", proprio), ("action", action)):
        a = _array(name, value, 2, "float32 [T,D]")
        same_length(name, a)
        if a.shape[1] < 1:
            raise ValueError(f"{name}: needs at least one value per frame, got {_describe(a)}")
        arrays[name] = _check_float(name, a, "[T,D]", np.float32)

    poses = _array("object_poses", object_poses, 4, "float64 [T,K,4,4]")
    if poses.shape[2:] != (4, 4):
        raise ValueError(f"object_poses: expected float64 [T,K,4,4], got {_describe(poses)}")
    same_length("object_poses", poses)
    poses = _check_float("object_poses", poses, "[T,K,4,4]", np.float64)
    names = _names("object_names", object_names, poses.shape[1], "objects in object_poses")
    if poses.size:
        last = np.abs(poses[:, :, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
        rot = poses[:, :, :3, :3]
        err = np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max(axis=(-1, -2))
        bad = (last > _POSE_ATOL) | (err > _ROT_ATOL) | (np.linalg.det(rot) <= 0)
        if bad.any():
            t, k = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(f"object_poses: frame {t}, object {names[k]!r} is not a rigid "
                             "transform (last row [0,0,0,1], rotation orthonormal, det +1)")

    mask = None
    if robot_visible_mask is not None:
        mask = _array("robot_visible_mask", robot_visible_mask, 3, "bool [T,H,W]")
        if mask.dtype != np.bool_ or mask.shape[1:] != (height, width):
            raise ValueError(f"robot_visible_mask: expected bool [T,{height},{width}] "
                             f"(rgb's size), got {_describe(mask)}")
        same_length("robot_visible_mask", mask)

    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(float(fps)) and float(fps) > 0):
        raise ValueError(f"fps: expected a positive number of frames per second, got {fps!r}")
    for name, value in (("source", source), ("task", task)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{name}: expected a non-empty string, got {value!r}")

    if robot_type is not None and (not isinstance(robot_type, str) or not robot_type):
        raise ValueError(f"robot_type: expected a non-empty string or None, got "
                         f"{robot_type!r}")
    column_names: dict[str, list[str] | None] = {}
    for name, value, array in (("proprio_names", proprio_names, "proprio"),
                               ("action_names", action_names, "action")):
        columns = arrays[array].shape[1]
        column_names[name] = None if value is None else _names(
            name, value, columns, f"columns of {array} ({array} is [T,{columns}])")
    return _Episode(rgb=np.ascontiguousarray(rgb_a), proprio=arrays["proprio"],
                    action=arrays["action"], object_poses=poses, object_names=names,
                    robot_visible_mask=mask, fps=float(fps), source=source, task=task,
                    metrics=_jsonable("metrics", metrics),
                    provenance=_jsonable("provenance", provenance), robot_type=robot_type,
                    proprio_names=column_names["proprio_names"],
                    action_names=column_names["action_names"])
