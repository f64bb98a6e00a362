"""Export time against the time to read the store once (issue #24's target: exports of a
20-episode store finish in <= 2x the time to read it once).

The store: ``--episodes`` episodes made with ``DatasetStore.write_episode`` — copies of the
episodes of ``--source`` (a store made by the convert flow; each copy gets its own id and is
committed like any episode) or, without ``--source``, synthetic ones (smooth colour fields
plus mild noise, ``--frames`` frames of ``--width`` x ``--height``, 18 proprio / action
columns like the XHand on its floating wrist). Converting 20 videos through the whole
pipeline takes about a minute per video on 2 cores, so the benchmark replicates instead;
what an export costs depends only on the arrays, not on how they were made.

Measured, in this order, after one untimed warm-up read (page cache warm for everyone):

* read: every array of every episode (obs/rgb, obs/proprio, action, object_poses) read
  once through ``DatasetStore.open_episode`` into numpy, best of ``--repeats``;
* lerobot: ``export_lerobot`` (parquet + H.264 MP4 + stats), best of ``--repeats``;
* diffusion-policy: ``export_diffusion_policy`` (zarr format 2), best of ``--repeats``.

The ratio that meets the target is wall time; the CPU time of each run (all threads,
``time.process_time``) is recorded beside it, as it is the steadier figure on a shared box.

    python benchmarks/export_speed.py --json benchmarks/results/export_speed_2core.json
    python benchmarks/export_speed.py --source STORE --json out.json   # copies of real episodes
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

DIM = 18  # XHand on a floating wrist: 6 wrist + 12 finger joints


def _synthetic(e: int, frames: int, height: int, width: int) -> dict[str, Any]:
    """The loader benchmark's synthetic episode (noise +-2) with this benchmark's attributes."""
    from loader_throughput import synthetic_episode

    return dict(**synthetic_episode(e, frames, height, width, noise=2),
                fps=30.0, source="synthetic", task="mustard", metrics={"sr": 1.0},
                provenance={"benchmark": "export_speed"}, robot_type="xhand_right",
                proprio_names=[f"q{i}" for i in range(DIM)],
                action_names=[f"q{i}_target" for i in range(DIM)])


def _copied(reader: Any) -> dict[str, Any]:
    return dict(rgb=np.asarray(reader.rgb[...]), proprio=np.asarray(reader.proprio[...]),
                action=np.asarray(reader.action[...]),
                object_poses=np.asarray(reader.object_poses[...]),
                object_names=reader.object_names, fps=reader.fps, source=reader.source,
                task=reader.task, metrics=reader.metrics, provenance=reader.provenance,
                robot_type=reader.robot_type, proprio_names=reader.proprio_names,
                action_names=reader.action_names)


def write_store(root: Path, episodes: int, source: str | None, frames: int, height: int,
                width: int) -> None:
    """``episodes`` episodes: cycled copies of ``source``'s, or synthetic ones."""
    from engine.store.store import DatasetStore

    store = DatasetStore(root, create=True)
    templates = None
    if source:
        src = DatasetStore(source, read_only=True)
        templates = [_copied(src.open_episode(e.id)) for e in src.episodes()]
        if not templates:
            raise SystemExit(f"{source}: no committed episodes to copy")
    for e in range(episodes):
        ep = templates[e % len(templates)] if templates else _synthetic(e, frames, height,
                                                                         width)
        store.write_episode(f"ep_{e:03d}", **ep)


def read_once(root: Path) -> int:
    """Read every array of every committed episode; returns the bytes read."""
    from engine.store.store import DatasetStore

    store = DatasetStore(root, read_only=True)
    total = 0
    for info in store.episodes():
        r = store.open_episode(info.id)
        for arr in (r.rgb, r.proprio, r.action, r.object_poses):
            total += np.asarray(arr[...]).nbytes
    return total


def _best(fn: Any, repeats: int) -> tuple[float, float, Any]:
    """(best wall s, CPU s of that run (all threads), the last result) of ``repeats`` runs."""
    best, cpu, result = float("inf"), float("inf"), None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        wall, used = time.perf_counter() - t0, time.process_time() - c0
        if wall < best:
            best, cpu = wall, used
    return best, cpu, result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", help="copy the episodes of this store (default: synthetic)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--frames", type=int, default=171, help="synthetic: frames per episode "
                    "(171 = 5.7 s at 30 fps, the convert flow's test episodes)")
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--preset", default="ultrafast", help="x264 preset of the LeRobot export")
    ap.add_argument("--target", type=float, default=2.0, help="export / read ratio to meet")
    ap.add_argument("--note", default="", help="recorded with the result (e.g. machine load)")
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)

    from engine.export import export_diffusion_policy, export_lerobot
    from engine.export.video import VideoOptions

    load_start = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="egoengine_export_speed_"))
    try:
        root = tmp / "store"
        t0 = time.perf_counter()
        write_store(root, a.episodes, a.source, a.frames, a.height, a.width)
        print(f"wrote {a.episodes} episodes in {time.perf_counter() - t0:.1f} s", flush=True)
        nbytes = read_once(root)  # warm-up: page cache
        read_s, read_cpu, _ = _best(lambda: read_once(root), a.repeats)
        print(f"read: {read_s:.2f} s, CPU {read_cpu:.2f} s ({nbytes / 2**20:.0f} MiB)",
              flush=True)
        results: dict[str, Any] = {}
        for name, fn in (("lerobot", lambda: export_lerobot(
                             root, tmp / "lerobot", overwrite=True,
                             video=VideoOptions(preset=a.preset))),
                         ("diffusion-policy", lambda: export_diffusion_policy(
                             root, tmp / "dp.zarr", overwrite=True))):
            seconds, cpu, summary = _best(fn, a.repeats)
            out = Path(summary["out"])
            size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
            results[name] = dict(seconds=round(seconds, 3), ratio=round(seconds / read_s, 2),
                                 cpu_s=round(cpu, 3), cpu_ratio=round(cpu / read_cpu, 2),
                                 meets_target=seconds / read_s <= a.target,
                                 output_mib=round(size / 2**20, 1))
            print(f"{name}: {seconds:.2f} s = {seconds / read_s:.2f} x read (target <= "
                  f"{a.target:g}); CPU {cpu:.2f} s = {cpu / read_cpu:.2f} x read's; "
                  f"{size / 2**20:.1f} MiB", flush=True)
        from engine.store.store import DatasetStore

        episodes = DatasetStore(root, read_only=True).episodes()
        frames = sum(e.frames for e in episodes)
        r0 = DatasetStore(root, read_only=True).open_episode(episodes[0].id)
        shape = list(r0.rgb.shape[1:])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    import av
    import pyarrow
    import zarr

    rec = dict(
        measured="export time vs reading every array of the store once (best of repeats, "
                 "page cache warm)",
        store=dict(episodes=a.episodes, frames=frames, frame_shape=shape,
                   made_by=f"copies of {a.source}" if a.source else "synthetic",
                   read_mib=round(nbytes / 2**20, 1)),
        lerobot_video=VideoOptions(preset=a.preset).to_dict(),
        read_s=round(read_s, 3), read_cpu_s=round(read_cpu, 3), exports=results, target_ratio=a.target,
        machine=dict(platform=platform.platform(), cpus=os.cpu_count(),
                     python=platform.python_version(), loadavg_start=load_start,
                     loadavg_end=os.getloadavg()),
        versions=dict(zarr=zarr.__version__, pyarrow=pyarrow.__version__,
                      av=av.__version__, numpy=np.__version__),
        note=a.note, command=" ".join(["python", "benchmarks/export_speed.py",
                                       *(argv if argv is not None else sys.argv[1:])]))
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(rec, indent=2) + "\n")
    print(f"wrote {a.json}")
    return 0 if all(r["meets_target"] for r in results.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
