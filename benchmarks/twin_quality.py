"""Quality of the digital twin (engine/twin) against the synthetic ground truth.

For every task × seed: synthesise the episode, run ``build_twin`` and measure:
  depth_absrel              stereo SGBM depth vs the true depth, mean |d - d*| / d* over
                            pixels valid in both (every ``--depth-stride``-th frame)
  depth_valid_fraction      fraction of all pixels with a valid stereo depth
  depth_valid_fraction_in_range
                            fraction of the pixels whose true depth is <= 3 m (the stereo
                            backends' range) that have a valid stereo depth: the synthetic
                            world has no walls, so 10-23 % of a frame is empty void (50 m)
                            and another ~13 % floor beyond 3 m, which no 6 cm baseline
                            measures; ``depth_valid_fraction`` counts them as missing
  dense_*                   the same three for the ``stereo_dense`` backend (filled)
  hand_mask_iou             twin arm/hand mask vs the true human mask (frames with a hand)
  object_pos_err_median_m / object_pos_err_p90_m / object_rot_err_median_deg
                            task object, frames where it is visible in the true label
                            image (>= 30 px); rotation error is symmetry-aware (below)
  ref_pos_err_* / ref_rot_err_*
                            the same errors, every frame, of the poses the solver's reference
                            is built from: frames whose twin confidence is below
                            solve.objective.reference_min_confidence interpolated from the
                            confident ones (engine/sim/problem.py); median / p90 / max
  seconds_per_frame         build_twin wall time / frames

Rotation symmetry: bodies of revolution (mustard, water bottle: the nozzle is a few mm
off-axis and not resolvable by depth ICP) are compared by the angle between their z
axes only; a cube is compared modulo its 4-fold z symmetry; other objects by
``mesh_symmetry`` of their mesh (usually "none": the full geodesic angle).

    python benchmarks/twin_quality.py --seeds 1 --json benchmarks/results/twin_quality.json
    python benchmarks/twin_quality.py --tasks mustard hammer --seed-start 5 --seeds 1 \
        --max-frames 30 --depth-stride 5 --twin-depth stereo_dense --json OUT.json
    python benchmarks/twin_quality.py ... --room textured --stereo-codec ffv1  # the
        textured room (walls, no void) with a lossless right view

Targets (brief): hand mask IoU >= 0.85, object position error median <= 0.01 m, rotation
error median <= 5 deg; issue #20 (stereo only, held-out seeds): depth absrel <= 0.05 with
>= 80 % of the pixels valid.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TASKS = ("mustard", "drawer", "hammer", "flower")
SYMMETRY = {"mustard": "z", "water_bottle": "z", "bottle": "z", "cube": "z4"}


def _depth_quality(ep, backend, stride: int, frames: int, max_depth_m: float = 3.0) -> dict:
    """absrel / valid fractions of ``backend`` on every ``stride``-th of the first
    ``frames`` frames, and its seconds per frame (definitions: module docstring)."""
    from engine.episode import iter_video
    rel, cov, cov_in, sec = [], [], [], []
    fx, B = ep.camera.fx, float(ep.stereo_baseline_m)
    pairs = zip(ep.rgb_frames(), iter_video(ep.root / ep.meta.stereo.right))
    for i, (left, right) in enumerate(pairs):
        if i >= frames:
            break
        if i % stride:
            continue
        t0 = time.perf_counter()
        d = backend.compute(left, right, fx, B)
        sec.append(time.perf_counter() - t0)
        g = ep.depth(i)
        v = (d > 0) & (g > 0)
        inr = (g > 0) & (g <= max_depth_m)
        cov.append(float((d > 0).mean()))
        cov_in.append(float((v & inr).sum() / max(1, inr.sum())))
        if v.any():
            rel.append(float(np.mean(np.abs(d[v] - g[v]) / g[v])))
    return dict(absrel=float(np.mean(rel)), valid=float(np.mean(cov)),
                valid_in_range=float(np.mean(cov_in)), seconds_per_frame=float(np.mean(sec)))


def _one(task: str, seed: int, root: Path, width: int, height: int, twin_depth: str,
         depth_stride: int, max_frames: int | None = None, room: str = "plain",
         stereo_codec: str = "mp4v", hand_tracks: str = "iid") -> dict:
    from engine.config import ObjectiveConfig, SynthConfig, TwinConfig
    from engine.episode import read_episode
    from engine.synth.generate import synthesize
    from engine.twin import (StereoDenseDepth, StereoSGBMDepth, build_twin, mesh_symmetry,
                             rotation_error_deg)
    from engine.twin.track_filter import interpolate_low_confidence

    out = root / f"{task}_{seed}"
    # hand tracks as configs/real_camera.yaml gives them (realistic, 8 mm) or i.i.d. 5 mm
    noise = dict(keypoint_noise_m=0.008) if hand_tracks == "realistic" else {}
    synthesize(task, seed, out, SynthConfig(width=width, height=height, preview=False,
                                            room=room, stereo_codec=stereo_codec,
                                            hand_tracks=hand_tracks, **noise))
    ep = read_episode(out)
    n = ep.num_frames if max_frames is None else min(ep.num_frames, int(max_frames))
    # stereo depth quality: the sparse SGBM and the dense (filled) backend
    sgbm = _depth_quality(ep, StereoSGBMDepth(), depth_stride, n)
    dense = _depth_quality(ep, StereoDenseDepth(), depth_stride, n)
    t0 = time.perf_counter()
    twin = build_twin(ep, TwinConfig(depth_source=twin_depth), max_frames=n)
    sec = time.perf_counter() - t0
    ious = []
    for i in range(n):
        gt = ep.gt_human_mask(i)
        if gt.sum() < 30:
            continue
        pred = twin.hand_masks[i]
        ious.append(float((pred & gt).sum() / max(1, (pred | gt).sum())))
    name = ep.task_object
    label = ep.gt_meta()["labels"].index(name) + 1
    vis = np.array([(ep.gt_object_labels(i) == label).sum() >= 30 for i in range(n)])
    est, gt_p = twin.object_poses[name], ep.gt_object_poses()[name][:n]
    sym = SYMMETRY.get(name) or mesh_symmetry(ep.meshes()[name])
    pos = np.linalg.norm(est[:, :3, 3] - gt_p[:, :3, 3], axis=1)[vis]
    rot = np.array([rotation_error_deg(a[:3, :3], b[:3, :3], sym)
                    for a, b in zip(est[vis], gt_p[vis])])
    # what the solver's reference is built from: low-confidence frames interpolated
    # (engine/sim/problem.py, solve.objective.reference_min_confidence), all frames
    conf = getattr(twin, "object_confidence", {}).get(name)
    ref = est if conf is None else interpolate_low_confidence(
        est, conf, ObjectiveConfig().reference_min_confidence)
    ref_pos = np.linalg.norm(ref[:, :3, 3] - gt_p[:, :3, 3], axis=1)
    ref_rot = np.array([rotation_error_deg(a[:3, :3], b[:3, :3], sym)
                        for a, b in zip(ref, gt_p)])
    return dict(task=task, seed=seed, frames=n, task_object=name, symmetry=sym,
                depth_absrel=sgbm["absrel"], depth_valid_fraction=sgbm["valid"],
                depth_valid_fraction_in_range=sgbm["valid_in_range"],
                dense_depth_absrel=dense["absrel"], dense_depth_valid_fraction=dense["valid"],
                dense_depth_valid_fraction_in_range=dense["valid_in_range"],
                dense_depth_seconds_per_frame=dense["seconds_per_frame"],
                hand_mask_iou=float(np.mean(ious)),
                object_pos_err_median_m=float(np.median(pos)),
                object_pos_err_p90_m=float(np.percentile(pos, 90)),
                object_rot_err_median_deg=float(np.median(rot)),
                ref_pos_err_median_m=float(np.median(ref_pos)),
                ref_pos_err_p90_m=float(np.percentile(ref_pos, 90)),
                ref_pos_err_max_m=float(ref_pos.max()),
                ref_rot_err_median_deg=float(np.median(ref_rot)),
                ref_rot_err_max_deg=float(ref_rot.max()),
                mean_confidence=None if conf is None else float(np.mean(conf)),
                reacquisitions=int(sum(r.get("reacquired", False) for r in twin.track_log)),
                visible_frames=int(vis.sum()), twin_depth_source=twin.depth_source,
                room=room, stereo_codec=stereo_codec, hand_tracks=hand_tracks,
                twin_match_fraction=twin.match_fraction,
                twin_fill_frames=int(sum(r.get("depth") == "filled" for r in twin.track_log)),
                table_height_err_m=abs(twin.alignment.table_height_m
                                       - ep.meta.extra["table_top_z_m"]),
                seconds_per_frame=sec / n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, required=True, help="write the report here")
    ap.add_argument("--seeds", type=int, default=1, help="how many seeds per task")
    ap.add_argument("--seed-start", type=int, default=0,
                    help="first seed (seeds seed-start .. seed-start+seeds-1)")
    ap.add_argument("--max-frames", type=int, default=None,
                    help="measure only the first frames of each episode (default: all)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--twin-depth", default="auto",
                    choices=["auto", "given", "stereo", "stereo_dense"],
                    help="depth the twin runs on (auto = the episode's given depth)")
    ap.add_argument("--depth-stride", type=int, default=10)
    ap.add_argument("--room", default="plain", choices=["plain", "textured"],
                    help="synth.room of the synthesised episodes")
    ap.add_argument("--stereo-codec", default="mp4v", choices=["mp4v", "ffv1"],
                    help="synth.stereo_codec (ffv1 = lossless right view)")
    ap.add_argument("--hand-tracks", default="iid", choices=["iid", "realistic"],
                    help="synth.hand_tracks (realistic = configs/real_camera.yaml's: "
                         "dropouts, occlusion-grown noise, 8 mm keypoint noise)")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="twin-quality-") as tmp:
        for task in a.tasks:
            for seed in range(a.seed_start, a.seed_start + a.seeds):
                try:
                    r = _one(task, seed, Path(tmp), a.width, a.height, a.twin_depth,
                             a.depth_stride, a.max_frames, a.room, a.stereo_codec,
                             a.hand_tracks)
                except Exception as e:  # one bad episode fails alone, reported
                    r = dict(task=task, seed=seed, error=f"{type(e).__name__}: {e}")
                rows.append(r)
                print(json.dumps(r), flush=True)
    keys = ("depth_absrel", "depth_valid_fraction", "depth_valid_fraction_in_range",
            "dense_depth_absrel", "dense_depth_valid_fraction",
            "dense_depth_valid_fraction_in_range", "dense_depth_seconds_per_frame",
            "hand_mask_iou", "object_pos_err_median_m",
            "object_pos_err_p90_m", "object_rot_err_median_deg", "seconds_per_frame",
            "table_height_err_m")
    ref_keys = ("ref_pos_err_median_m", "ref_pos_err_p90_m", "ref_pos_err_max_m",
                "ref_rot_err_median_deg", "ref_rot_err_max_deg")
    ok = [r for r in rows if "error" not in r]

    def agg(rs: list[dict]) -> dict:
        return {k: float(np.mean([r[k] for r in rs])) for k in keys
                + tuple(k for k in ref_keys if all(k in r for r in rs))} if rs else {}

    report = dict(
        per_task={t: agg([r for r in ok if r["task"] == t]) for t in a.tasks},
        overall=agg(ok), episodes=rows, failed=len(rows) - len(ok),
        config=dict(seeds=a.seeds, seed_start=a.seed_start, width=a.width, height=a.height,
                    twin_depth=a.twin_depth, max_frames=a.max_frames,
                    depth_stride=a.depth_stride, room=a.room, stereo_codec=a.stereo_codec,
                    hand_tracks=a.hand_tracks),
        machine=dict(platform=platform.platform(), python=sys.version.split()[0],
                     cpus=os.cpu_count()),
        targets=dict(hand_mask_iou=">= 0.85", object_pos_err_median_m="<= 0.01",
                     object_rot_err_median_deg="<= 5", depth_absrel="<= 0.05",
                     depth_valid_fraction=">= 0.8"))
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report["overall"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
