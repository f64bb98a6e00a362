"""Do the GPU rollout backends agree with the CPU one on the solver scene? Same initial
state, same noisy controls (the reference's first ``--steps`` control steps plus MPC-like
noise, as in rollout_throughput), one chunk: per backend, the object position error
(m), rotation error (rad), robot joint error and the agreement of the thumb / other-finger
contact flags against ``mujoco.rollout``. ``cpu-jitter`` (the CPU backend again, controls
perturbed by 1e-5) gives the floor: how far contact-rich rollouts drift apart by themselves.

    python benchmarks/backend_agreement.py --case benchmarks/.suite/mustard_0 \
        --config configs/sim_mjx.yaml --backends warp --json OUT

JSON: ``{"records": [{backend, batch, steps, obj_pos_err_m: {median, p95, max},
obj_rot_err_rad: {...}, joint_err: {...}, contact_agreement, contact_rate_cpu,
contact_rate_backend}], "meta": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, float).ravel()
    return dict(median=float(np.median(x)), p95=float(np.percentile(x, 95)), max=float(x.max()))


def _quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.abs((a * b).sum(-1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="benchmarks/.suite/mustard_0")
    ap.add_argument("--config")
    ap.add_argument("--backends", default="warp")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--start", type=int, default=60,
                    help="control step to start from (the reference replayed on the CPU up to "
                         "there): mustard_0's fingers reach the bottle from step 63")
    ap.add_argument("--json", required=True)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)

    from benchmarks.rollout_throughput import _controls
    from engine.config import load_config
    from engine.sim import CPURollout

    from benchmarks.suite import load_case
    from engine.sim.rollout import make_backend

    cfg = load_config(a.config, a.overrides)
    c = Path(a.case)
    pb = load_case(c, cfg)
    s0 = pb.scene.initial_state()
    if a.start > 0:  # the state after replaying the reference's first ``start`` steps
        s0 = CPURollout(pb.scene).rollout(s0, pb.reference.ctrl[None, 1:a.start + 1]).state[0, -1]
    u = _controls(pb, a.batch, a.steps, seed=1, start=a.start)
    ref = CPURollout(pb.scene).rollout(s0, u)
    recs = []
    for name in a.backends.split(","):
        t0 = time.perf_counter()
        if name == "cpu-jitter":  # the chaos floor: the CPU itself with 1e-5 control noise
            jit = np.random.default_rng(2).normal(0.0, 1e-5, u.shape)
            tr = CPURollout(pb.scene).rollout(s0, u + jit)
        else:
            tr = make_backend(pb.scene, name).rollout(s0, u)
        first_s = time.perf_counter() - t0
        fl_a = np.concatenate([ref.thumb_contact, ref.other_contact], -1)
        fl_b = np.concatenate([tr.thumb_contact, tr.other_contact], -1)
        rec = dict(backend=name, batch=a.batch, steps=a.steps, first_call_s=round(first_s, 1),
                   obj_pos_err_m=_stats(np.linalg.norm(ref.obj_pos - tr.obj_pos, axis=-1)),
                   obj_rot_err_rad=_stats(_quat_angle(ref.obj_quat, tr.obj_quat)),
                   joint_err=_stats(np.abs(ref.qpos[..., :18] - tr.qpos[..., :18])),
                   contact_agreement=float((fl_a == fl_b).mean()),
                   contact_rate_cpu=float(fl_a.mean()), contact_rate_backend=float(fl_b.mean()))
        recs.append(rec)
        print(json.dumps(rec), flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(dict(records=recs, meta=dict(
        command=" ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), case=c.name,
        config=a.config, overrides=a.overrides, date=time.strftime("%Y-%m-%d %H:%M:%S"))),
        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
