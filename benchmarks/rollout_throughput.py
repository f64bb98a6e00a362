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
# JAX takes 75 % of the GPU at start by default; MuJoCo Warp allocates beside it (its
# contact and constraint buffers grow with the batch): let both share the card
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


def _gpu_name() -> str | None:
    try:
        return subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                              capture_output=True, text=True, timeout=20).stdout.strip() or None
    except Exception:
        return None


def _gpu_memory_mb() -> float | None:
    """Peak bytes in use on the default JAX device (MiB), where the runtime reports it."""
    try:
        import jax
        st = jax.devices()[0].memory_stats() or {}
        v = st.get("peak_bytes_in_use") or st.get("bytes_in_use")
        return round(v / 2**20, 1) if v else None
    except Exception:
        return None


def _controls(pb, batch: int, steps: int, seed: int = 0, start: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = pb.reference.ctrl[start + 1:start + steps + 1]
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
    cpu = {r["batch"]: r["steps_per_s"] for r in records if r["backend"] == "cpu"}
    ratios = {}
    for name in sorted({r["backend"] for r in records} - {"cpu"}):
        gpu_b = {r["batch"]: r["steps_per_s"] for r in records if r["backend"] == name}
        ratio = {str(B): gpu_b[B] / cpu[B] for B in sorted(set(cpu) & set(gpu_b))}
        if cpu and gpu_b:
            ratio["best_vs_best"] = max(gpu_b.values()) / max(cpu.values())
        ratios[name] = ratio
    out = dict(records=records, ratio_mjx_over_cpu=ratios.get("mjx", {}),
               ratio_over_cpu=ratios, meta=dict(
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
    ap.add_argument("--mjx-batches", default="256,1024,4096",
                    help="batch sizes of the GPU backends (mjx, warp)")
    ap.add_argument("--mjx-jax-batches", help="batches of the mjx (JAX) backend only "
                    "(default: --mjx-batches); it is far slower than warp on a GPU")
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
    from engine.sim import CPURollout

    from benchmarks.suite import load_case
    from engine.sim.rollout import make_backend

    cfg = load_config(a.config, a.overrides)
    c = Path(a.case)
    pb = load_case(c, cfg)
    s0 = pb.scene.initial_state()
    S = pb.scene.substeps
    records = []
    gpu = _gpu_name()
    t_start = time.perf_counter()
    for backend in a.backends.split(","):
        spec = {"cpu": a.cpu_batches, "mjx": a.mjx_jax_batches or a.mjx_batches}
        batches = [int(b) for b in spec.get(backend, a.mjx_batches).split(",")]
        if backend == "cpu":
            be = CPURollout(pb.scene, a.threads)
            device = f"cpu {be.threads} threads ({platform.processor() or platform.machine()})"
        for B in batches:
            if time.perf_counter() - t_start > a.max_seconds:
                print(f"skipping {backend} batch {B}: --max-seconds spent", flush=True)
                continue
            u = _controls(pb, B, a.steps)
            compile_s = None
            if backend != "cpu":
                t0 = time.perf_counter()
                be = make_backend(pb.scene, backend)  # one compile per (batch, horizon)
                be.rollout(s0, u)
                compile_s = time.perf_counter() - t0
                import jax
                device = f"{jax.devices()[0].platform} {gpu or jax.devices()[0]}"
            dt, reps = _time(be, s0, u, a.min_seconds)
            mem = _gpu_memory_mb() if backend != "cpu" else None
            rec = dict(backend=backend, batch=B, steps_per_s=B * a.steps * S / dt,
                       control_steps_per_s=B * a.steps / dt, device=device,
                       seconds_per_call=dt, repeats=reps, horizon=a.steps, substeps=S)
            if compile_s is not None:
                rec["compile_s"] = round(compile_s, 1)
            if mem is not None:
                rec["gpu_peak_mb"] = mem
            records.append(rec)
            print(json.dumps(rec), flush=True)
            _write(a, records, pb, gpu, c)  # partial results survive a timeout
        if backend == "cpu":
            be.close()
    _write(a, records, pb, gpu, c)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
