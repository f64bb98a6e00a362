"""Rollout throughput: simulator (physics) steps per second against batch size, per backend.

The scene is a real solver problem (default: the suite's ``mustard_0`` — XHand on a
floating wrist, the mustard bottle's convex hulls, the plate, the table), the controls are
the reference's first ``--steps`` control steps plus noise, as MPC samples them. CPU:
``mujoco.rollout`` on all cores; MJX: ``jit(vmap(scan))`` on the default JAX device, timed
after its compile (reported separately). Both backends run in the same process on the same
scene, so the MJX/CPU ratio is measured on one machine.

    python benchmarks/rollout_throughput.py --json benchmarks/results/rollout_throughput_cpu.json \
        --backends cpu
    # on a GPU machine:
    python benchmarks/rollout_throughput.py --json OUT --backends cpu,mjx \
        --mjx-batches 1024,4096,16384

JSON: ``{"records": [{backend, batch, steps_per_s, control_steps_per_s, device, seconds,
compile_s?}], "ratio_mjx_over_cpu": {...}, "meta": {...}}``. ``key=value`` items are
config overrides (e.g. ``sim.robot_self_collision=false``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _gpu_name() -> str | None:
    try:
        return subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                              capture_output=True, text=True, timeout=20).stdout.strip() or None
    except Exception:
        return None


def _controls(pb, batch: int, steps: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = pb.reference.ctrl[1:steps + 1]
    noise = rng.normal(0.0, 1.0, (batch, steps, u.shape[1])) * np.r_[[0.005] * 3, [0.03] * 3,
                                                                   [0.1] * 12]
    return np.clip(u[None] + noise, pb.scene.ctrl_low, pb.scene.ctrl_high)


def _time(be, s0, u, min_s: float) -> tuple[float, int]:
    be.rollout(s0, u)  # warm-up (MJX: compile)
    n, t0 = 0, time.perf_counter()
    while True:
        be.rollout(s0, u)
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_s:
            return dt / n, n


def _write(a, records, pb, gpu, c) -> None:
    ratio = {}
    cpu = {r["batch"]: r["steps_per_s"] for r in records if r["backend"] == "cpu"}
    mjx = {r["batch"]: r["steps_per_s"] for r in records if r["backend"] == "mjx"}
    for B in sorted(set(cpu) & set(mjx)):
        ratio[str(B)] = mjx[B] / cpu[B]
    if cpu and mjx:
        ratio["best_vs_best"] = max(mjx.values()) / max(cpu.values())
    out = dict(records=records, ratio_mjx_over_cpu=ratio, meta=dict(
        command=" ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), gpu=gpu,
        machine=f"{platform.node()} {platform.machine()} {os.cpu_count()} cores",
        scene=pb.scene.info, case=c.name, config=a.config, overrides=a.overrides,
        date=time.strftime("%Y-%m-%d %H:%M:%S")))
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--backends", default="cpu")
    ap.add_argument("--cpu-batches", default="1,16,64,256,1024,4096")
    ap.add_argument("--mjx-batches", default="256,1024,4096")
    ap.add_argument("--steps", type=int, default=20, help="control steps per rollout")
    ap.add_argument("--case", default="benchmarks/.suite/mustard_0")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--min-seconds", type=float, default=2.0)
    ap.add_argument("--max-seconds", type=float, default=1e9,
                    help="skip the remaining batch sizes once this much time is spent")
    ap.add_argument("--config", help="YAML preset, e.g. configs/sim_mjx.yaml")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)

    from engine.config import load_config
    from engine.sim import CPURollout, MJXRollout, load_problem

    cfg = load_config(a.config, a.overrides)
    c = Path(a.case)
    pb = load_problem(c / "episode", c / "twin", c / "retarget", cfg)
    s0 = pb.scene.initial_state()
    S = pb.scene.substeps
    records = []
    gpu = _gpu_name()
    t_start = time.perf_counter()
    for backend in a.backends.split(","):
        batches = [int(b) for b in (a.cpu_batches if backend == "cpu" else a.mjx_batches)
                   .split(",")]
        if backend == "cpu":
            be = CPURollout(pb.scene, a.threads)
            device = f"cpu {be.threads} threads ({platform.processor() or platform.machine()})"
        for B in batches:
            if time.perf_counter() - t_start > a.max_seconds:
                print(f"skipping {backend} batch {B}: --max-seconds spent", flush=True)
                continue
            u = _controls(pb, B, a.steps)
            compile_s = None
            if backend == "mjx":
                t0 = time.perf_counter()
                be = MJXRollout(pb.scene)  # one compiled function per (batch, horizon)
                be.rollout(s0, u)
                compile_s = time.perf_counter() - t0
                import jax
                device = f"{jax.devices()[0].platform} {gpu or jax.devices()[0]}"
            dt, reps = _time(be, s0, u, a.min_seconds)
            rec = dict(backend=backend, batch=B, steps_per_s=B * a.steps * S / dt,
                       control_steps_per_s=B * a.steps / dt, device=device,
                       seconds_per_call=dt, repeats=reps, horizon=a.steps, substeps=S)
            if compile_s is not None:
                rec["compile_s"] = round(compile_s, 1)
            records.append(rec)
            print(json.dumps(rec), flush=True)
            _write(a, records, pb, gpu, c)  # partial results survive a timeout
        if backend == "cpu":
            be.close()
    _write(a, records, pb, gpu, c)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
