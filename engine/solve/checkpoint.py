"""Chunk checkpoints of a chunked solve (MPC / RL / adaptive).

After every committed chunk the solver's whole state goes into one file,
``DIR/chunks.npz``, written to a temporary name and renamed (atomic on POSIX): the next
chunk start, the executed state, the nominal controls, the outputs so far, the chunk
records, the simulator steps spent, the NumPy generator's state and the RL agent's
parameters — and, for adaptive backtracking, the same for the state before the last
chunk. A solve started again with the same ``DIR`` resumes after the last committed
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
        arrays: dict[str, np.ndarray] = {}
        meta = dict(fingerprint=self.fp, wall_s=st.get("wall_s", 0.0),
                    rng=ctx.rng.bit_generator.state, loop=_pack(st, "", arrays))
        snap = st.get("snap")
        agents = [ctx.rl_agent.state() if ctx.rl_agent is not None else None, None]
        if snap is not None:
            meta["snap"] = dict(loop=_pack(snap["st"], "snap_", arrays), rng=snap["rng"],
                                level=snap["level"])
            agents[1] = snap["agent"]
        tmp = self.dir / (FILE + ".tmp.npz")
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8),
                     agents=np.frombuffer(pickle.dumps(agents), np.uint8), **arrays)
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
                loop = _unpack(meta["loop"], "", z)
                agents = pickle.loads(z["agents"].tobytes())
                snap = None
                if "snap" in meta:
                    snap = dict(st=_unpack(meta["snap"]["loop"], "snap_", z),
                                rng=meta["snap"]["rng"], level=meta["snap"]["level"],
                                agent=agents[1])
        except (OSError, ValueError, KeyError, EOFError, pickle.UnpicklingError):
            return False  # a torn or foreign file: start over (it is overwritten)
        st.clear()
        st.update(loop, snap=snap, wall_s=float(meta["wall_s"]))
        ctx.rng.bit_generator.state = meta["rng"]
        if agents[0] is not None:
            from .rl import ResidualPPO
            ctx.rl_agent = ResidualPPO.from_state(agents[0])
        self.resumed_at = st["k0"]
        return True


def _pack(st: dict, prefix: str, arrays: dict) -> dict:
    """The chunk loop's state ``st`` → JSON-able meta; its arrays into ``arrays``."""
    for k in ("state", "prev", "nominal"):
        arrays[prefix + k] = np.asarray(st[k])
    n = len(st["out"]["e"])
    if n:
        for k in _OUT:
            arrays[f"{prefix}out_{k}"] = np.concatenate(st["out"][k])
    return dict(k0=st["k0"], sim=st["sim"], tau_fail=st["tau_fail"], chunks=st["chunks"],
                ladder_from=st["ladder_from"], backtracks=st["backtracks"],
                retries=st["retries"], has_out=bool(n))


def _unpack(meta: dict, prefix: str, z) -> dict:
    out = {k: ([z[f"{prefix}out_{k}"].copy()] if meta["has_out"] else []) for k in _OUT}
    return dict(k0=int(meta["k0"]), sim=int(meta["sim"]), tau_fail=meta["tau_fail"],
                chunks=meta["chunks"], ladder_from=int(meta["ladder_from"]),
                backtracks=int(meta["backtracks"]), retries=int(meta.get("retries", 0)),
                state=z[prefix + "state"].copy(),
                prev=z[prefix + "prev"].copy(), nominal=z[prefix + "nominal"].copy(), out=out)
