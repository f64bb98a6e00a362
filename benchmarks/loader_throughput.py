"""Samples/s of the store -> policy loader against the samples/s one training step consumes
(issue #21's target: the loader delivers >= 2x what a CPU training step consumes).

Writes a store of synthetic episodes (640x480 frames like the convert flow's, smooth
colour fields plus noise so zstd has realistic work; 18 proprio / action columns like the
XHand on its floating wrist) with ``DatasetStore.write_episode``, or reads ``--store``, and
measures, with the default :class:`PolicyConfig`:

* loader: ``policy_dataset`` through a DataLoader with ``--workers`` workers, shuffled,
  batch ``config.batch_size``; the first epoch (every frame decoded from zarr and resized,
  worker start-up included) and the second (frames from the per-worker caches);
* training step: ``train_step`` (forward, backward, clip, fused AdamW) on one fixed batch,
  at torch's default thread count and at one thread;
* both together: training steps fed by the loader (they share the cores).

    python benchmarks/loader_throughput.py --json benchmarks/results/loader_throughput_2core.json
    OMP_WAIT_POLICY=PASSIVE python benchmarks/loader_throughput.py \
        --json benchmarks/results/loader_throughput_2core_omp_passive.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DIM = 18  # XHand on a floating wrist: 6 wrist + 12 finger joints


def synthetic_episode(e: int, frames: int, height: int, width: int,
                      noise: int = 4) -> dict[str, Any]:
    """Episode ``e``'s arrays (seeded by ``e``): ``frames`` RGB frames of height x width px
    (smooth colour fields upsampled from 6 x 8, plus uniform noise of +-``noise``), 18
    proprio columns (sines) and the next row as the action, one static object."""
    import cv2

    rng = np.random.default_rng(e)
    coarse = rng.integers(0, 256, (frames, 6, 8, 3), dtype=np.uint8)
    rgb = np.stack([cv2.resize(c, (width, height), interpolation=cv2.INTER_LINEAR)
                    for c in coarse])
    rgb = np.clip(rgb.astype(np.int16) + rng.integers(-noise, noise + 1, rgb.shape), 0, 255
                  ).astype(np.uint8)
    t = np.linspace(0, 1, frames, dtype=np.float32)[:, None]
    proprio = np.sin(3 * t + rng.normal(size=(1, DIM))).astype(np.float32)
    return dict(rgb=rgb, proprio=proprio, action=np.roll(proprio, -1, axis=0),
                object_poses=np.tile(np.eye(4), (frames, 1, 1, 1)), object_names=["box"])


def write_store(root: Path, episodes: int, frames: int, height: int, width: int) -> None:
    """``episodes`` synthetic episodes of ``frames`` frames of height x width px."""
    from engine.store.store import DatasetStore

    store = DatasetStore(root, create=True)
    names = [f"joint_{i}" for i in range(DIM)]
    for e in range(episodes):
        store.write_episode(
            f"ep_{e:03d}", **synthetic_episode(e, frames, height, width),
            fps=30.0, source="synthetic", task="mustard", metrics={"success": True},
            provenance={"code_version": "benchmark"}, robot_type="xhand",
            proprio_names=names, action_names=[f"{n}_act" for n in names])


def time_loader(ds: Any, batch_size: int, workers: int, epochs: int) -> dict[str, Any]:
    """Samples/s per epoch, over the whole epoch (the first one includes starting the
    workers; ``first_batch_s`` says how long the first batch took)."""
    import torch
    from torch.utils.data import DataLoader

    loader = DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=workers,
                        persistent_workers=workers > 0, drop_last=True,
                        generator=torch.Generator().manual_seed(0))
    out = []
    for _ in range(epochs):
        t_start = time.perf_counter()
        it = iter(loader)
        n = int(next(it)["rgb"].shape[0])
        t_first = time.perf_counter()
        n += sum(int(b["rgb"].shape[0]) for b in it)
        dt = time.perf_counter() - t_start
        out.append(dict(samples=n, wall_s=round(dt, 3), samples_per_s=round(n / dt, 1),
                        first_batch_s=round(t_first - t_start, 3)))
    return dict(workers=workers, batch_size=batch_size, epochs=out)


def time_train(policy: Any, batch: dict[str, Any], steps: int, threads: int) -> dict[str, Any]:
    """Seconds per ``train_step`` on ``batch`` at ``threads`` intra-op threads (after two
    warm-up steps)."""
    import torch

    from engine.policy.modeling import make_optimizer, train_step

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        opt = make_optimizer(policy)
        for _ in range(2):
            train_step(policy, opt, batch)
        t0 = time.perf_counter()
        for _ in range(steps):
            train_step(policy, opt, batch)
        step_s = (time.perf_counter() - t0) / steps
    finally:
        torch.set_num_threads(before)
    n = int(batch["rgb"].shape[0])
    return dict(threads=threads, steps=steps, step_s=round(step_s, 4),
                samples_per_s=round(n / step_s, 1))


def time_fed(policy: Any, ds: Any, batch_size: int, workers: int, steps: int,
             threads: int) -> dict[str, Any]:
    """Seconds per training step when each batch comes from the loader (after two)."""
    import torch
    from torch.utils.data import DataLoader

    from engine.policy.modeling import make_optimizer, train_step

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    loader = DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=workers,
                        persistent_workers=False, drop_last=True,
                        generator=torch.Generator().manual_seed(1))
    try:
        opt = make_optimizer(policy)

        def forever() -> Any:
            while True:
                yield from loader

        it = forever()
        for _ in range(2):
            train_step(policy, opt, next(it))
        t0 = time.perf_counter()
        for _ in range(steps):
            train_step(policy, opt, next(it))
        step_s = (time.perf_counter() - t0) / steps
    finally:
        torch.set_num_threads(before)
    return dict(threads=threads, workers=workers, steps=steps, step_s=round(step_s, 4),
                samples_per_s=round(batch_size / step_s, 1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", help="an existing store (default: write a synthetic one)")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--train-steps", type=int, default=6)
    ap.add_argument("--note", default="", help="recorded with the result (e.g. machine load)")
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)

    import torch

    from engine.policy import PolicyConfig
    from engine.policy.data import policy_dataset
    from engine.policy.modeling import FlowMatchingPolicy
    from engine.policy.normalize import compute_stats

    load_start = os.getloadavg()
    tmp = None
    if a.store:
        root = Path(a.store)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="egoengine_loader_"))
        root = tmp / "store"
        t0 = time.perf_counter()
        write_store(root, a.episodes, a.frames, a.height, a.width)
        print(f"wrote {a.episodes} x {a.frames} frames of {a.width}x{a.height} in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
    try:
        config = PolicyConfig()
        stats = compute_stats(root)
        ds = policy_dataset(root, config, stats)
        loader = time_loader(ds, config.batch_size, a.workers, epochs=2)
        print("loader", json.dumps(loader), flush=True)
        policy = FlowMatchingPolicy(config, stats)
        batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=config.batch_size,
                                                      shuffle=True)))
        default_threads = torch.get_num_threads()
        train = [time_train(policy, batch, a.train_steps, t)
                 for t in sorted({default_threads, 1}, reverse=True)]
        print("train", json.dumps(train), flush=True)
        best = min(train, key=lambda r: r["step_s"])
        fed = time_fed(policy, policy_dataset(root, config, stats), config.batch_size,
                       a.workers, a.train_steps, best["threads"])
        print("fed", json.dumps(fed), flush=True)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    cold = loader["epochs"][0]["samples_per_s"]
    rec = dict(
        store=str(a.store) if a.store else dict(episodes=a.episodes, frames=a.frames,
                                                 height=a.height, width=a.width),
        config=config.model_dump(mode="json"), loader=loader, train=train,
        train_fed_by_loader=fed,
        ratio_cold_loader_to_train=round(cold / best["samples_per_s"], 2),
        target="loader samples/s >= 2 x the samples/s a CPU training step consumes",
        machine=f"{platform.node()} {platform.machine()} {os.cpu_count()} cores",
        torch=torch.__version__, torch_threads_default=torch.get_num_threads(),
        omp_wait_policy=os.environ.get("OMP_WAIT_POLICY"),
        loadavg_start=[round(x, 2) for x in load_start],
        loadavg_end=[round(x, 2) for x in os.getloadavg()], note=a.note,
        command=" ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        date=time.strftime("%Y-%m-%d %H:%M:%S"))
    print(json.dumps(rec))
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(rec, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
