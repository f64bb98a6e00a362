"""Training a policy from the store: episode selection, the cache key, checkpoints that
survive ``kill -9``, and the loop (no Prefect; ``flows/train.py`` wraps it as a flow).

``train_policy(store, out_dir, config, selection, steps=..., ...)``:

1. selects committed episodes by task / source / success / id list
   (:class:`EpisodeSelection`; an empty selection is one :class:`EmptySelectionError`
   naming the store and the filters);
2. computes the **cache key** (:func:`plan_training`): ``stage_key("train", TRAIN_VERSION,
   {"episode:<id>": <attempt>, ...}, {"policy": PolicyConfig, "steps": N})``. An episode's
   attempt id (uuid4, one per write, never rewritten) is what identifies its committed data:
   re-committing an id makes a new attempt, so a changed episode changes the key. A user
   ResNet-18 file enters by its content hash. When ``artifacts/train/<key>/`` is already
   committed in the work folder the call returns at once (``cached: true``);
3. trains, writing a checkpoint every ``checkpoint_every`` steps into
   ``artifacts/train/.work-<key>/step-<NNNNNNNN>/`` (``model.safetensors``,
   ``optimizer.safetensors``, ``state.json``: step, loss history, optimizer hyper-parameters;
   written into a temp folder, renamed into place: a folder of that name is complete). A
   run of the same key resumes from the newest complete checkpoint;
4. commits the model folder ``artifacts/train/<key>/`` (:meth:`ArtifactStore.open_dir`:
   manifest last, one rename) and copies it to ``out_dir`` (when given).

Determinism: the batch of step s (its frame indices), its flow-matching noise and its
dropout masks are functions of ``(config.seed, s)`` only (:func:`step_seed`), so a resumed
run needs no RNG state from the checkpoint and ends with the same weights, bit for bit on
the same device and thread count, as an uninterrupted one.

Model folder (``engine.policy.io`` layout plus the training record)::

    config.json, stats.json, model.safetensors   as save_policy writes them
    loss.json      {"step": [1..N], "loss": [...]}: the flow-matching loss of every step
    loss.png       the loss curve (raw and a moving average), drawn with OpenCV
    train.json     what was trained on and how: key, episodes + attempts, steps, device, times
    manifest.json  the artifact store's (files + hashes, summary)
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from engine.config.loader import load_model
from engine.errors import EgoEngineError
from engine.store.artifacts import ArtifactStore
from engine.store.backends import fsync_dir, is_url, write_file_atomic
from engine.store.hashing import hash_file, hash_json, stage_key
from engine.store.reader import EpisodeInfo
from engine.store.store import DatasetStore

from .configuration import PolicyConfig

__all__ = ["STAGE", "TRAIN_VERSION", "DeviceError", "EmptySelectionError", "EpisodeSelection",
           "TrainPlan", "TrainProgress", "check_model_out", "export_model", "load_policy_config",
           "plan_training", "resolve_device", "select_episodes", "step_batches", "step_seed",
           "train_policy"]

log = logging.getLogger(__name__)

#: Bump whenever the training code changes what a run of the same key produces.
TRAIN_VERSION = "1"
#: Artifact stage name: model folders live under ``<work>/artifacts/train/<key>/``.
STAGE = "train"
CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "egoengine-train-checkpoint", 1
_STEP_PREFIX = "step-"
#: Checkpoints kept in the work folder (the newest ones; older are deleted).
KEEP_CHECKPOINTS = 2

Device = Literal["auto", "cpu", "cuda"]


class EmptySelectionError(EgoEngineError, ValueError):
    """No committed episode of the store matches the selection (permanent)."""


class DeviceError(EgoEngineError, ValueError):
    """The device asked for is not there (``cuda`` without a CUDA build or GPU)."""


# ---------------------------------------------------------------------------- selection
class EpisodeSelection(BaseModel):
    """Which committed episodes of a store to train on; the filters combine (AND).

    ``success_only`` keeps episodes whose success ``sr`` (the store's ``metrics["sr"]``,
    else boolean ``metrics["success"]``) is 1.0; an episode without one is left out.
    ``episodes``: only these ids (every one must be committed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: str | None = Field(default=None, description="keep only this task, e.g. mustard")
    source: str | None = Field(default=None, description="keep only this source, e.g. "
                               "synthetic")
    success_only: bool = Field(default=False, description="keep only successful episodes "
                               "(sr = 1)")
    episodes: list[str] | None = Field(default=None, description="keep only these episode "
                                       "ids")

    def describe(self) -> str:
        """The filters as one phrase, e.g. ``task='mustard', success_only``."""
        parts = [f"{k}={getattr(self, k)!r}" for k in ("task", "source")
                 if getattr(self, k) is not None]
        if self.success_only:
            parts.append("success_only")
        if self.episodes is not None:
            parts.append(f"episodes={self.episodes}")
        return ", ".join(parts) or "no filters"


def select_episodes(store: DatasetStore, selection: EpisodeSelection) -> list[EpisodeInfo]:
    """The committed episodes of ``store`` that ``selection`` keeps, sorted by id.
    Raises :class:`EmptySelectionError` (naming the store and the filters) when none is
    left, ``KeyError``-like :class:`EmptySelectionError` for ids that are not committed."""
    infos = store.episodes()
    if selection.episodes is not None:
        have = {e.id for e in infos}
        missing = [i for i in selection.episodes if i not in have]
        if missing:
            raise EmptySelectionError(f"{store.root}: no committed episode(s) {missing} "
                                      f"(the store has {len(infos)} committed episodes)")
        wanted = set(selection.episodes)
        infos = [e for e in infos if e.id in wanted]
    if selection.task is not None:
        infos = [e for e in infos if e.task == selection.task]
    if selection.source is not None:
        infos = [e for e in infos if e.source == selection.source]
    if selection.success_only:
        infos = [e for e in infos if e.sr is not None and e.sr >= 1.0]
    if not infos:
        total = len(store.episodes())
        raise EmptySelectionError(f"{store.root}: no committed episode matches the "
                                  f"selection ({selection.describe()}); the store has "
                                  f"{total} committed episode(s)")
    return sorted(infos, key=lambda e: e.id)


# ---------------------------------------------------------------------------- config
def load_policy_config(path: str | os.PathLike[str] | None = None,
                       overrides: Sequence[str] = ()) -> PolicyConfig:
    """A :class:`PolicyConfig`: defaults, then the YAML file at ``path`` (a mapping of its
    fields, optionally under a top-level ``policy:`` key), then ``key=value`` overrides
    (``hidden_dim=64``, ``image_size_px=[48,64]``). Raises :class:`engine.config.ConfigError`, one line
    per problem naming the file or ``override`` and the key (the engine config's loader)."""
    return load_model(PolicyConfig, path, overrides, section="policy", example="hidden_dim=64")


# ---------------------------------------------------------------------------- plan / key
@dataclass(frozen=True)
class TrainPlan:
    """What a training run is, before it runs: its key and inputs."""

    key: str
    store: str
    episodes: list[EpisodeInfo]
    config: PolicyConfig  # the effective one (batch size included)
    steps: int
    inputs: dict[str, str]  # name -> content identity (attempt id, file hash)

    @property
    def frames(self) -> int:
        return sum(e.frames for e in self.episodes)


def _open_store(store: DatasetStore | str | os.PathLike[str]) -> DatasetStore:
    return store if isinstance(store, DatasetStore) else DatasetStore(
        store if is_url(str(store)) else Path(store), read_only=True)


def plan_training(store: DatasetStore | str | os.PathLike[str], config: PolicyConfig,
                  selection: EpisodeSelection, steps: int) -> TrainPlan:
    """Select the episodes and compute the cache key (module docstring)."""
    if steps < 1:
        raise ValueError(f"steps: must be >= 1, got {steps}")
    ds = _open_store(store)
    episodes = select_episodes(ds, selection)
    inputs = {f"episode:{e.id}": e.attempt for e in episodes}
    if config.resnet18_weights is not None:
        weights = Path(config.resnet18_weights)
        if not weights.is_file():
            raise FileNotFoundError(f"resnet18_weights {weights}: no such file")
        inputs["resnet18_weights"] = hash_file(weights)
    policy = config.model_dump(mode="json")
    policy.pop("resnet18_weights")  # a path: its content is in inputs
    key = stage_key(STAGE, TRAIN_VERSION, inputs, {"policy": policy, "steps": int(steps)})
    return TrainPlan(key=key, store=str(ds.root), episodes=episodes, config=config,
                     steps=int(steps), inputs=inputs)


# ---------------------------------------------------------------------------- determinism
def step_seed(seed: int, step: int) -> int:
    """The 63-bit seed of training step ``step`` (0-based) of a run seeded ``seed``."""
    state = np.random.SeedSequence([int(seed) & (2**63 - 1), int(step)]).generate_state(2)
    return int((int(state[0]) << 32 | int(state[1])) & (2**63 - 1))


def step_batches(frames: int, batch_size: int, seed: int, start: int, stop: int
                 ) -> Iterator[list[int]]:
    """Frame indices of steps ``start .. stop - 1``: the sample stream is epoch after epoch
    of a permutation of the ``frames`` indices (epoch e's permutation seeded by
    ``(seed, e)``), cut into batches of ``batch_size``; batch s depends only on
    ``(seed, s)``, so a resumed run sees the batches an uninterrupted one would."""
    if frames < 1:
        raise ValueError("no frames to sample from")
    perms: dict[int, np.ndarray] = {}
    for s in range(start, stop):
        batch = []
        for k in range(s * batch_size, (s + 1) * batch_size):
            epoch, pos = divmod(k, frames)
            if epoch not in perms:
                perms.clear()  # at most two epochs are ever needed at once
                perms[epoch] = np.random.default_rng([int(seed) & (2**63 - 1), epoch,
                                                      0x5EED]).permutation(frames)
            batch.append(int(perms[epoch][pos]))
        yield batch


def resolve_device(device: str) -> Any:
    """``auto``: CUDA when available, else the CPU; ``cpu``; ``cuda`` (:class:`DeviceError`
    when there is none)."""
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    if device == "cuda" or device.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise DeviceError(f"device {device!r}: torch {torch.__version__} sees no CUDA "
                              "device (use --device cpu or auto)")
        return torch.device(device)
    raise DeviceError(f"device {device!r}: expected auto, cpu or cuda")


# ---------------------------------------------------------------------------- checkpoints
def _safetensors() -> Any:
    import safetensors.torch

    return safetensors.torch


def _flatten_optimizer(optimizer: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """A torch optimizer's state dict as (tensors for safetensors, JSON for the rest)."""
    import torch

    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, state in sd["state"].items():
        for name, value in state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{index}.{name}"] = value.detach().to("cpu").contiguous()
            else:
                scalars.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": sd["param_groups"], "state_scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        _, index, field = name.split(".", 2)
        state.setdefault(int(index), {})[field] = value
    for index, values in meta.get("state_scalars", {}).items():
        state.setdefault(int(index), {}).update(values)
    groups = []
    for group in meta["param_groups"]:
        group = dict(group)
        if isinstance(group.get("betas"), list):
            group["betas"] = tuple(group["betas"])
        groups.append(group)
    return {"state": state, "param_groups": groups}


def save_checkpoint(work: Path, key: str, step: int, policy: Any, optimizer: Any,
                    losses: list[float]) -> Path:
    """Write checkpoint ``step`` (steps done) under ``work``: files into a temp folder,
    ``state.json`` last, then one rename to ``step-<NNNNNNNN>``; older checkpoints beyond
    :data:`KEEP_CHECKPOINTS` are deleted. Returns its folder."""
    st = _safetensors()
    work.mkdir(parents=True, exist_ok=True)
    final = work / f"{_STEP_PREFIX}{step:08d}"
    tmp = work / f".tmp-{final.name}-{uuid.uuid4().hex}"
    tmp.mkdir()
    try:
        model = {k: v.detach().to("cpu").contiguous() for k, v in policy.state_dict().items()}
        st.save_file(model, str(tmp / "model.safetensors"))
        opt_tensors, opt_meta = _flatten_optimizer(optimizer)
        st.save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
        for name in ("model.safetensors", "optimizer.safetensors"):
            with open(tmp / name, "rb") as f:
                os.fsync(f.fileno())
        state = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "key": key,
                 "step": step, "losses": losses, "optimizer": opt_meta,
                 "written_at": datetime.now(UTC).isoformat(timespec="milliseconds")}
        write_file_atomic(tmp / "state.json", json.dumps(state).encode("utf-8"))
        if final.exists():  # the same step again (a re-run that had not got further)
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.rename(tmp, final)
        except OSError as e:  # a concurrent run of the same key wrote this step first:
            if e.errno not in (errno.EEXIST, errno.ENOTEMPTY):  # the same content, keep it
                raise
        fsync_dir(work)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    for old in _checkpoints(work)[KEEP_CHECKPOINTS:]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _checkpoints(work: Path) -> list[Path]:
    """Checkpoint folders under ``work``, newest (highest step) first."""
    if not work.is_dir():
        return []
    found = [p for p in work.iterdir() if p.is_dir() and p.name.startswith(_STEP_PREFIX)
             and p.name[len(_STEP_PREFIX):].isdigit()]
    return sorted(found, key=lambda p: int(p.name[len(_STEP_PREFIX):]), reverse=True)


def load_latest_checkpoint(work: Path, key: str, policy: Any, optimizer: Any
                           ) -> tuple[int, list[float]] | None:
    """Load the newest readable checkpoint of ``key`` into ``policy`` / ``optimizer``;
    ``(step, losses)``, or ``None`` when there is none. An unreadable one is skipped
    with a warning (the next older is tried)."""
    st = _safetensors()
    folders = _checkpoints(work)
    if not folders:
        return None
    # a checkpoint that fails half-way must not leave its tensors behind
    policy_before = {k: v.clone() for k, v in policy.state_dict().items()}
    optimizer_before = optimizer.state_dict()
    for folder in folders:
        try:
            state = json.loads((folder / "state.json").read_text(encoding="utf-8"))
            if state.get("format") != CHECKPOINT_FORMAT or state.get("key") != key:
                raise ValueError(f"not a checkpoint of key {key[:12]}")
            device = policy.device
            model = st.load_file(str(folder / "model.safetensors"), device=str(device))
            opt = st.load_file(str(folder / "optimizer.safetensors"), device=str(device))
            step, losses = int(state["step"]), [float(x) for x in state["losses"]]
            if len(losses) != step:
                raise ValueError(f"{len(losses)} losses for step {step}")
            policy.load_state_dict(model, strict=True)
            optimizer.load_state_dict(_unflatten_optimizer(opt, state["optimizer"]))
        except Exception as e:  # noqa: BLE001 - any damage: try the next older one
            log.warning("%s: unreadable checkpoint, skipped (%s: %s)", folder,
                        type(e).__name__, e)
            policy.load_state_dict(policy_before)
            optimizer.load_state_dict(optimizer_before)
            continue
        return step, losses
    return None


# ---------------------------------------------------------------------------- outputs
def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over at most ``window`` values (the first ones over fewer)."""
    x = np.asarray(values, dtype=np.float64)
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def plot_loss(losses: Sequence[float], path: Path, title: str = "training loss") -> None:
    """The loss curve as a PNG (640x360): every step (light) and a moving average over
    ~2 % of the steps (dark), linear axes, drawn with OpenCV (matplotlib is not a
    dependency)."""
    import cv2

    w, h, left, right, top, bottom = 640, 360, 70, 20, 30, 40
    img = np.full((h, w, 3), 255, np.uint8)
    y = np.asarray(losses, dtype=np.float64)
    n = len(y)
    lo, hi = float(y.min()), float(y.max())
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5

    def pts(values: np.ndarray) -> np.ndarray:
        xs = left + (np.arange(n) / max(1, n - 1)) * (w - left - right)
        ys = top + (hi - values) / (hi - lo) * (h - top - bottom)
        return np.stack([xs, ys], 1).round().astype(np.int32).reshape(-1, 1, 2)

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    cv2.polylines(img, [pts(y)], False, (235, 190, 150), 1, cv2.LINE_AA)
    cv2.polylines(img, [pts(moving_average(y, max(1, n // 50)))], False, (160, 60, 0), 2,
                  cv2.LINE_AA)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    cv2.putText(img, title, (left, 20), font, 0.5, black, 1, cv2.LINE_AA)
    cv2.putText(img, f"{hi:.4g}", (5, top + 5), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.putText(img, f"{lo:.4g}", (5, h - bottom), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.putText(img, "1", (left - 3, h - bottom + 15), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.putText(img, f"step {n}", (w - right - 70, h - bottom + 15), font, 0.4, black, 1,
                cv2.LINE_AA)
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: could not encode the loss plot")
    path.write_bytes(png.tobytes())


def _is_model_folder(folder: Path) -> bool:
    try:
        meta = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("format") == "egoengine-policy"


def check_model_out(out_dir: str | os.PathLike[str]) -> None:
    """Raise :class:`EgoEngineError` unless ``out_dir`` is missing, an empty folder or an
    earlier model folder (which :func:`export_model` replaces)."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not _is_model_folder(out))):
        raise EgoEngineError(f"{out}: exists and is not an empty folder or a model folder "
                             "(give a new folder, or an earlier model folder to replace)")


def export_model(model_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> Path:
    """Copy the committed model folder ``model_dir`` to ``out_dir``: into a temp folder
    beside it, then renamed into place (an earlier model folder there is replaced; anything
    else is refused, :func:`check_model_out`). Returns ``out_dir``."""
    src, out = Path(model_dir), Path(out_dir)
    check_model_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex}"
    old = out.parent / f".{out.name}.old-{uuid.uuid4().hex}"
    try:
        shutil.copytree(src, tmp)
        if out.exists():
            os.rename(out, old)
        os.rename(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return out


# ---------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class TrainProgress:
    """One progress report: ``step`` steps of ``steps`` done (``start`` were done before
    this run, from a checkpoint), the last step's loss, seconds since this run started and
    the estimated seconds left (``None`` before the first timed step)."""

    step: int
    steps: int
    start: int
    loss: float | None
    elapsed_s: float
    eta_s: float | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


ProgressFn = Callable[[TrainProgress], None]


def _work_root(store: str, work: str | os.PathLike[str] | None) -> Path:
    if work is not None:
        return Path(work).resolve()
    if is_url(store):
        raise EgoEngineError(f"store {store} is a URL: give work, a local folder for the "
                             "checkpoints and the model artifact")
    return Path(store).resolve()


def train_policy(store: DatasetStore | str | os.PathLike[str],
                 out_dir: str | os.PathLike[str] | None, config: PolicyConfig,
                 selection: EpisodeSelection | None = None, *, steps: int,
                 batch_size: int | None = None, checkpoint_every: int = 100,
                 device: str = "auto", num_workers: int = 0,
                 work: str | os.PathLike[str] | None = None,
                 progress: ProgressFn | None = None) -> dict[str, Any]:
    """Train a policy on the selected episodes of ``store`` for ``steps`` steps (see the
    module docstring); returns the summary (also the artifact manifest's ``summary``):
    ``key``, ``model`` (the committed model folder), ``out``, ``cached``, ``resumed_from``
    (the checkpoint step this run started at, 0 for a fresh start), ``final_loss``,
    ``device``, ``seconds`` and ``steps_per_s`` (of this run's steps), episodes and frames.

    ``batch_size`` overrides ``config.batch_size``; ``work`` holds the checkpoints and the
    model artifact (default: the store folder; required for a store URL); ``num_workers``
    DataLoader worker processes (0: in this process)."""
    import torch

    selection = selection or EpisodeSelection()
    if batch_size is not None:
        config = PolicyConfig.model_validate({**config.model_dump(), "batch_size": batch_size})
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every: must be >= 1, got {checkpoint_every}")
    if out_dir is not None:
        check_model_out(out_dir)  # before hours of training, not after
    ds_store = _open_store(store)
    plan = plan_training(ds_store, config, selection, steps)
    artifacts = ArtifactStore(_work_root(str(ds_store.root), work))
    manifest = artifacts.lookup(STAGE, plan.key)
    if manifest is not None:
        summary = dict(manifest["summary"], cached=True, out=None,
                       model=str(artifacts.dir_of(manifest)))
        if out_dir is not None:
            summary["out"] = str(export_model(artifacts.dir_of(manifest), out_dir))
        return summary
    dev = resolve_device(device)

    from torch.utils.data import DataLoader

    from engine.store.frame_index import FrameIndex

    from .data import policy_dataset
    from .io import save_policy
    from .modeling import FlowMatchingPolicy, make_optimizer, train_step
    from .normalize import compute_stats

    index = FrameIndex(ds_store, [e.id for e in plan.episodes])
    if [e.attempt for e in index.episodes] != [e.attempt for e in plan.episodes]:
        raise EgoEngineError(f"{ds_store.root}: episodes were re-committed while training "
                             "started; run again")
    stats = compute_stats(index)
    dataset = policy_dataset(index, config, stats)
    policy = FlowMatchingPolicy(config, stats).to(dev)
    optimizer = make_optimizer(policy)
    work_dir = artifacts.work_dir(STAGE, plan.key)
    resumed = load_latest_checkpoint(work_dir, plan.key, policy, optimizer)
    start, losses = resumed if resumed is not None else (0, [])
    if resumed is not None:
        log.info("%s: resuming from checkpoint step %d of %d", work_dir, start, steps)

    loader = DataLoader(dataset, batch_sampler=list(step_batches(
        len(dataset), config.batch_size, config.seed, start, steps)),
        num_workers=num_workers, pin_memory=dev.type == "cuda",
        persistent_workers=False)
    t0 = time.perf_counter()
    report = progress or (lambda p: None)
    report(TrainProgress(start, steps, start, losses[-1] if losses else None, 0.0, None))
    generator = torch.Generator(device=dev)
    cuda_devices = [dev.index or 0] if dev.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda_devices):  # the caller's RNG is left alone
        for step, batch in enumerate(loader, start=start):
            seed = step_seed(config.seed, step)
            torch.manual_seed(seed)  # dropout
            generator.manual_seed(seed)  # tau and the noise a0
            batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
            losses.append(train_step(policy, optimizer, batch, generator))
            done = step + 1
            elapsed = time.perf_counter() - t0
            rate = (done - start) / elapsed if elapsed > 0 else None
            report(TrainProgress(done, steps, start, losses[-1], elapsed,
                                 (steps - done) / rate if rate else None))
            if done % checkpoint_every == 0 and done < steps:
                save_checkpoint(work_dir, plan.key, done, policy, optimizer, losses)
    seconds = time.perf_counter() - t0
    policy.train(False)
    summary: dict[str, Any] = {
        "key": plan.key, "train_version": TRAIN_VERSION, "store": plan.store,
        "episodes": [e.id for e in plan.episodes], "frames": plan.frames,
        "steps": steps, "batch_size": config.batch_size, "resumed_from": start,
        "final_loss": losses[-1], "loss_first": losses[0],
        "loss_last_10pct_mean": float(np.mean(losses[-max(1, steps // 10):])),
        "device": str(dev), "device_name": (torch.cuda.get_device_name(dev)
                                            if dev.type == "cuda" else "cpu"),
        "torch_threads": torch.get_num_threads(), "seconds": round(seconds, 3),
        "steps_per_s": round((steps - start) / seconds, 4) if seconds > 0 else None,
        "cached": False,
    }
    config_hash = hash_json(config.model_dump(mode="json"))
    with artifacts.open_dir(STAGE, plan.key, stage_version=TRAIN_VERSION, inputs=plan.inputs,
                            config_hash=config_hash) as handle:
        save_policy(policy.to("cpu"), handle.path)
        (handle.path / "loss.json").write_text(json.dumps(
            {"step": list(range(1, steps + 1)), "loss": losses}) + "\n", encoding="utf-8")
        plot_loss(losses, handle.path / "loss.png",
                  f"flow-matching loss, {steps} steps, batch {config.batch_size}")
        record = {**summary, "attempts": {e.id: e.attempt for e in plan.episodes},
                  "selection": selection.model_dump(mode="json"),
                  "config": config.model_dump(mode="json"),
                  "finished_at": datetime.now(UTC).isoformat(timespec="milliseconds")}
        (handle.path / "train.json").write_text(json.dumps(record, indent=2) + "\n",
                                                encoding="utf-8")
        handle.summary.update(summary)
    assert handle.manifest is not None
    summary = dict(handle.manifest["summary"])
    summary.update(model=str(artifacts.dir_of(handle.manifest)), out=None)
    shutil.rmtree(work_dir, ignore_errors=True)  # the checkpoints are no longer needed
    if out_dir is not None:
        summary["out"] = str(export_model(summary["model"], out_dir))
    return summary
