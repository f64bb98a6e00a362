"""Quality and speed of human → XHand retargeting (engine/retarget).

For every task × seed: simulate the synthetic episode (physics only, no rendering), recreate
the noisy hand tracks exactly as ``engine.synth.generate.synthesize`` writes them to
hands.npz (same rng stream, ``synth.keypoint_noise_m``), retarget the task's hand and report,
per task and overall:

  tip_err_median_m, tip_err_p90_m      robot fingertip vs its target (scaled, palm-relative
                                        human fingertip placed on the robot wrist), all tips
  tip_err_clean_median_m               the same vs targets from the noise-free landmarks
  wrist_rot_err_median_deg             robot wrist vs tracked human wrist orientation
  joint_limit_violations               finger joint values outside their range (must be 0)
  self_collisions                      frames with penetrating robot-hand contacts (must be 0)
  fps_per_hand                         frames retargeted per second, one hand, this machine
  collision_backoffs                   frames whose IK step was shortened to avoid penetration
  max_finger_step_rad                  largest finger joint change between frames

    python benchmarks/retarget_quality.py --seeds 2 --json benchmarks/results/retarget_quality.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

TASKS = ("mustard", "drawer", "hammer", "flower")


def _one(task: str, seed: int, overrides: list[str]) -> dict:
    from engine.config import load_config
    from engine.retarget.cli_entry import count_limit_violations, count_self_collisions
    from engine.retarget.retarget import TIP_LANDMARKS, retarget_hand
    from engine.synth.generate import _noisy_tracks, simulate_episode

    cfg = load_config(None, overrides)
    scfg = cfg.synth.model_copy(update=dict(width=96, height=72, preview=False,
                                            write_stereo=False))
    e = simulate_episode(task, seed, scfg)
    side = e.spec.hand_side
    k = 1 if side == "right" else 0
    tracks = _noisy_tracks(e.rng, e.res.landmarks, e.res.wrist_pose, scfg.keypoint_noise_m, k)
    t0 = time.perf_counter()
    res = retarget_hand(tracks.keypoints[:, k], tracks.wrist_pose[:, k],
                        tracks.confidence[:, k], side, cfg.retarget)
    seconds = time.perf_counter() - t0
    # targets from the clean landmarks, with the same scale and the robot's own wrist
    from engine.robots.xhand import wrist_pose
    W, lm = e.res.wrist_pose, e.res.landmarks
    rel = np.einsum("nji,nkj->nki", W[:, :3, :3], lm[:, list(TIP_LANDMARKS)] - W[:, None, :3, 3])
    R = np.stack([wrist_pose(q)[1] for q in res.q_ref[:, :6]])
    clean_target = np.einsum("nij,nkj->nki", R, res.scale * rel) + res.q_ref[:, None, :3]
    clean_err = np.linalg.norm(res.tip_pos_m - clean_target, axis=-1)
    return dict(task=task, seed=seed, frames=int(e.n), scale=res.scale,
                tip_err=res.tip_err_m.ravel().tolist(), clean_err=clean_err.ravel().tolist(),
                wrist_deg=np.degrees(res.wrist_rot_err_rad).tolist(),
                joint_limit_violations=count_limit_violations(res),
                self_collisions=count_self_collisions(res), seconds=seconds,
                backoffs=res.collision_backoffs,
                finger_step=float(np.abs(np.diff(res.q_ref[:, 6:], axis=0)).max()))


def _agg(rows: list[dict]) -> dict:
    tip = np.concatenate([r["tip_err"] for r in rows])
    clean = np.concatenate([r["clean_err"] for r in rows])
    wrist = np.concatenate([r["wrist_deg"] for r in rows])
    frames = sum(r["frames"] for r in rows)
    return dict(episodes=len(rows), frames=frames,
                tip_err_median_m=float(np.median(tip)),
                tip_err_p90_m=float(np.percentile(tip, 90)),
                tip_err_clean_median_m=float(np.median(clean)),
                wrist_rot_err_median_deg=float(np.median(wrist)),
                joint_limit_violations=int(sum(r["joint_limit_violations"] for r in rows)),
                self_collisions=int(sum(r["self_collisions"] for r in rows)),
                fps_per_hand=float(frames / sum(r["seconds"] for r in rows)),
                collision_backoffs=int(sum(r["backoffs"] for r in rows)),
                max_finger_step_rad=float(max(r["finger_step"] for r in rows)),
                scale_range=[float(min(r["scale"] for r in rows)),
                             float(max(r["scale"] for r in rows))])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("overrides", nargs="*", help="config overrides, e.g. retarget.ik_iterations=6")
    a = p.parse_args(argv)
    rows = []
    for task in a.tasks:
        for seed in range(a.seeds):
            r = _one(task, seed, a.overrides)
            print(f"{task} seed {seed}: {r['frames']} frames, scale {r['scale']:.3f}, "
                  f"tip median {np.median(r['tip_err']) * 1000:.1f} mm, "
                  f"{r['frames'] / r['seconds']:.0f} fps", flush=True)
            rows.append(r)
    report = dict(
        machine=dict(platform=platform.platform(), cpus=os.cpu_count(),
                     processor=platform.processor() or platform.machine(),
                     python=sys.version.split()[0],
                     load_avg=list(os.getloadavg())),
        command=" ".join(["python", "benchmarks/retarget_quality.py", *(argv or sys.argv[1:])]),
        overrides=a.overrides,
        per_task={t: _agg([r for r in rows if r["task"] == t]) for t in a.tasks},
        overall=_agg(rows))
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(report, indent=2))
    print(json.dumps({k: report[k] for k in ("machine", "per_task", "overall")}, indent=2))
    overall = report["overall"]
    ok = overall["joint_limit_violations"] == 0 and overall["self_collisions"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
