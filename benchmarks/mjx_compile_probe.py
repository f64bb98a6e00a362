"""Where does MJX spend its compile time on the solver scene? Times, at one batch size,
(a) ``jit(vmap(mjx.step))``, (b) one control step (``fori_loop`` over the physics
substeps) and (c) the project's full ``MJXRollout`` over ``--steps`` control steps: for
each, lower / compile seconds and steps/s after compiling. Prints one JSON line per stage.

    python benchmarks/mjx_compile_probe.py --case .devsuite/mustard_0 \
        --config configs/sim_mjx.yaml --batch 4096 --json OUT
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="benchmarks/.suite/mustard_0")
    ap.add_argument("--config")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--stages", default="a,b,c")
    ap.add_argument("--json", required=True)
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from engine.config import load_config
    from engine.sim import MJXRollout

    from benchmarks.suite import load_case

    cfg = load_config(a.config, a.overrides)
    c = Path(a.case)
    pb = load_case(c, cfg)
    m = pb.scene.model_no_contact_sensors or pb.scene.model
    S, B = pb.scene.substeps, a.batch
    recs: list[dict] = []

    def emit(**r):
        r.update(batch=B, device=str(jax.devices()[0]))
        recs.append(r)
        print(json.dumps(r), flush=True)
        Path(a.json).write_text(json.dumps(dict(records=recs, scene=pb.scene.info), indent=2))

    mx = mjx.put_model(m)
    d0 = mjx.make_data(mx)
    nc = int(d0._impl.contact.dist.shape[0]) if hasattr(d0, "_impl") else int(d0.contact.dist.shape[0])
    emit(stage="model", ncon=nc, ngeom=int(m.ngeom), nv=int(m.nv), nefc=int(getattr(d0._impl, "efc_J", np.zeros((0,))).shape[0]) if hasattr(d0, "_impl") else None)
    s0 = pb.scene.initial_state()
    qpos = jnp.tile(jnp.asarray(s0[1:1 + m.nq], jnp.float32), (B, 1))
    qvel = jnp.zeros((B, m.nv), jnp.float32)
    u = jnp.tile(jnp.asarray(pb.reference.ctrl[1], jnp.float32), (B, 1))
    dB = jax.vmap(lambda q, v, c: mjx.make_data(mx).replace(qpos=q, qvel=v, ctrl=c))(qpos, qvel, u)

    def timed(name, fn, args, phys_steps):
        t0 = time.perf_counter()
        lo = jax.jit(fn).lower(*args)
        t1 = time.perf_counter()
        co = lo.compile()
        t2 = time.perf_counter()
        out = co(*args)
        jax.block_until_ready(out)
        n, t3 = 0, time.perf_counter()
        while time.perf_counter() - t3 < 1.5:
            out = co(*args)
            jax.block_until_ready(out)
            n += 1
        dt = (time.perf_counter() - t3) / n
        emit(stage=name, lower_s=round(t1 - t0, 1), compile_s=round(t2 - t1, 1),
             steps_per_s=B * phys_steps / dt, seconds_per_call=dt)

    st = a.stages.split(",")
    if "a" in st:
        timed("a_step", jax.vmap(lambda d: mjx.step(mx, d)), (dB,), 1)
    if "b" in st:
        timed("b_control_step", jax.vmap(
            lambda d: jax.lax.fori_loop(0, S, lambda _, x: mjx.step(mx, x), d)), (dB,), S)
    if "c" in st:
        rng = np.random.default_rng(0)
        ctrl = np.repeat(pb.reference.ctrl[None, 1:a.steps + 1], B, 0).astype(np.float32)
        ctrl += rng.normal(0, 0.003, ctrl.shape).astype(np.float32)
        be = MJXRollout(pb.scene)
        t0 = time.perf_counter()
        be.rollout(s0, ctrl)
        t1 = time.perf_counter()
        n, t2 = 0, time.perf_counter()
        while time.perf_counter() - t2 < 1.5:
            be.rollout(s0, ctrl)
            n += 1
        dt = (time.perf_counter() - t2) / n
        emit(stage="c_rollout", first_call_s=round(t1 - t0, 1), steps=a.steps,
             steps_per_s=B * a.steps * S / dt, seconds_per_call=dt)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
