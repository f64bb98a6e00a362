"""Quality report of the synthetic world (issue: foundation and synthetic world).

For every task × seed: synthesise the episode (in a fresh process, to measure its own
peak RSS), then measure against the episode's ground truth:
  human_success_rate, keypoints_in_mask, object_mask_iou, seconds_per_episode, peak_rss_mb.

    python benchmarks/synth_quality.py --seeds 20 --json benchmarks/results/synth_quality.json

Prints what it measured, on which machine, with which config. Targets (issue): human
success >= 0.9, keypoints in mask >= 0.95, object mask IoU >= 0.95, a 10 s episode in
<= 3 min and <= 4 GB on the 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TASKS = ("mustard", "drawer", "hammer", "flower")


def _one(args) -> dict:
    task, seed, root, overrides, seconds, stride = args
    from engine.config import load_config
    from engine.episode import read_episode
    from engine.synth.generate import synthesize
    from engine.synth.quality import keypoints_in_mask, object_mask_iou

    cfg = load_config(None, overrides).synth
    out = Path(root) / f"{task}_seed{seed}"
    t0 = time.perf_counter()
    summary = synthesize(task, seed, out, cfg, seconds=seconds)
    wall = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    ep = read_episode(out)
    rec = dict(task=task, seed=seed, frames=summary["frames"], video_seconds=summary["seconds"],
               human_success=summary["human_success"], seconds_per_episode=wall,
               peak_rss_mb=rss_mb, timings_s=summary["timings_s"])
    rec.update(keypoints_in_mask(ep, stride=stride))
    rec.update(object_mask_iou(ep, stride=stride))
    ep.close()
    if not summary["human_success"]:
        rec["criteria"] = summary["success_criteria"]
    shutil.rmtree(out, ignore_errors=True)
    return rec


def _aggregate(recs: list[dict]) -> dict:
    f = lambda k: float(np.nanmean([r[k] for r in recs]))  # noqa: E731
    return dict(episodes=len(recs), human_success_rate=f("human_success"),
                keypoints_in_mask=f("keypoints_in_mask"), object_mask_iou=f("object_mask_iou"),
                seconds_per_episode=f("seconds_per_episode"),
                seconds_per_episode_max=float(max(r["seconds_per_episode"] for r in recs)),
                video_seconds=f("video_seconds"),
                peak_rss_mb=float(max(r["peak_rss_mb"] for r in recs)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--jobs", type=int, default=1, help="episodes in parallel (1 = honest timing)")
    p.add_argument("--stride", type=int, default=2, help="evaluate masks every N-th frame")
    p.add_argument("--ten-second", action="store_true",
                   help="also time one 10 s mustard episode alone (jobs=1)")
    p.add_argument("overrides", nargs="*", help="config overrides, e.g. synth.width=320")
    a = p.parse_args(argv)
    root = tempfile.mkdtemp(prefix="synth_quality_")
    work = [(t, s, root, a.overrides, None, a.stride) for t in a.tasks for s in range(a.seeds)]
    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    recs = []
    with ctx.Pool(a.jobs, maxtasksperchild=1) as pool:
        for i, r in enumerate(pool.imap_unordered(_one, work)):
            recs.append(r)
            print(f"[{i + 1}/{len(work)}] {r['task']} seed {r['seed']}: success={r['human_success']} "
                  f"kp_in_mask={r['keypoints_in_mask']:.3f} iou={r['object_mask_iou']:.3f} "
                  f"{r['seconds_per_episode']:.1f}s {r['peak_rss_mb']:.0f}MB", flush=True)
    ten = None
    if a.ten_second:
        with ctx.Pool(1, maxtasksperchild=1) as pool:
            ten = pool.apply(_one, (("mustard", 0, root, a.overrides, 10.0, a.stride),))
    shutil.rmtree(root, ignore_errors=True)
    recs.sort(key=lambda r: (TASKS.index(r["task"]), r["seed"]))
    from engine.config import dump_config, load_config
    report = dict(
        command=" ".join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:])),
        machine=dict(platform=platform.platform(), cpus=os.cpu_count(),
                     processor=platform.processor() or platform.machine(),
                     mujoco_gl=os.environ.get("MUJOCO_GL")),
        jobs=a.jobs, mask_stride=a.stride,
        config=dump_config(load_config(None, a.overrides).synth),
        per_task={t: _aggregate([r for r in recs if r["task"] == t]) for t in a.tasks},
        overall=_aggregate(recs), wall_s=time.perf_counter() - t0,
        ten_second_episode=ten, failures=[r for r in recs if not r["human_success"]],
        episodes=recs)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(report, indent=2, default=float))
    print(json.dumps(dict(per_task=report["per_task"], overall=report["overall"]), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
