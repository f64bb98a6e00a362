"""Chunk checkpoints of a chunked solve (MPC / RL / adaptive).

After every committed chunk the solver's whole state goes into one file,
``DIR/chunks.npz``, written to a temporary name and renamed (atomic on POSIX): the next
chunk start, the executed state, the nominal controls, the outputs so far, the chunk
records, the simulator steps spent, the NumPy generator's state and the RL agent's
parameters. A solve started again with the same ``DIR`` resumes after the last committed
chunk; with a seeded configuration it ends with the same result as an uninterrupted run
(the CPU backend is deterministic). A checkpoint written for another problem, mode or
configuration (its fingerprint differs) is ignored and overwritten.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path

import numpy as np

from engine.config import SolveConfig
from engine.sim.problem import Problem

FILE = "chunks.npz"
_OUT = ("ctrl", "q", "p", "quat", "e", "c")


def fingerprint(problem: Problem, cfg: SolveConfig, mode: str) -> str:
    """sha256 of the mode, the solve config and the reference (controls, object poses)."""
    h = hashlib.sha256()
    h.update(mode.encode())
    h.update(cfg.model_dump_json().encode())
    ref = problem.reference
    for a in (ref.ctrl, ref.obj_pos, ref.obj_quat):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    h.update(str(problem.scene.info).encode())
    return h.hexdigest()


class ChunkCheckpoint:
    """Save / restore the chunk loop's state in ``directory`` (module docs)."""

    def __init__(self, directory: str | Path, problem: Problem, cfg: SolveConfig,
                 mode: str) -> None:
        self.dir = Path(directory)
        self.path = self.dir / FILE
        self.fp = fingerprint(problem, cfg, mode)
        self.resumed_at: int | None = None

    def save(self, st: dict, ctx) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        meta = dict(fingerprint=self.fp, k0=st["k0"], sim=st["sim"], tau_fail=st["tau_fail"],
                    chunks=st["chunks"], wall_s=st.get("wall_s", 0.0),
                    rng=ctx.rng.bit_generator.state)
        arrays = {f"out_{k}": np.concatenate(st["out"][k]) for k in _OUT}
        agent = pickle.dumps(ctx.rl_agent.state() if ctx.rl_agent is not None else None)
        tmp = self.dir / (FILE + ".tmp.npz")
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8),
                     state=st["state"], prev=st["prev"], nominal=st["nominal"],
                     agent=np.frombuffer(agent, np.uint8), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def restore(self, st: dict, ctx) -> bool:
        """Fill ``st`` (and the generator / RL agent of ``ctx``) from the checkpoint;
        False when there is none for this solve."""
        if not self.path.exists():
            return False
        try:
            with np.load(self.path) as z:
                meta = json.loads(z["meta"].tobytes().decode())
                if meta["fingerprint"] != self.fp:
                    return False
                st.update(k0=int(meta["k0"]), sim=int(meta["sim"]), tau_fail=meta["tau_fail"],
                          chunks=meta["chunks"], wall_s=float(meta["wall_s"]),
                          state=z["state"].copy(), prev=z["prev"].copy(),
                          nominal=z["nominal"].copy(),
                          out={k: [z[f"out_{k}"].copy()] for k in _OUT})
                agent = pickle.loads(z["agent"].tobytes())
        except (OSError, ValueError, KeyError, EOFError, pickle.UnpicklingError):
            return False  # a torn or foreign file: start over (it is overwritten)
        ctx.rng.bit_generator.state = meta["rng"]
        if agent is not None:
            from .rl import ResidualPPO
            ctx.rl_agent = ResidualPPO.from_state(agent)
        self.resumed_at = st["k0"]
        return True
