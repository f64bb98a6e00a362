"""Replay and MPC solvers over chunks of the reference (paper §3.2.2, appendix).

Time indexing: the reference has frames 0..T (``Reference.ctrl`` [T+1, nu]); the robot
starts at frame 0 and control step k (k = 0..T−1) applies the target of frame k+1 and is
scored against the object reference of frame k+1. A solve therefore has T control steps.

* Replay: roll the retargeted reference once (T simulator steps).
* MPC: chunks of ``chunk_steps`` (H); for each chunk, a sampling search over the window of
  ``window_chunks`` chunks (two by default) from the simulator state at the chunk boundary:
  ``samples`` control sequences per iteration (the current nominal + knot noise, linearly
  interpolated over the window; noise annealed per iteration), scored with the full
  objective (mean over domain-randomised copies), softmax-weighted update of the nominal,
  early stop once the best sample is feasible over the window and stops improving. The
  chunk executes the first H steps of the best sample; the rest of the window warm-starts
  the next chunk. An infeasible chunk ends the episode at its termination step.

Every simulator (control) step spent is counted: all samples, all DR copies, every
iteration — the Cost metric of the appendix.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from engine.config import SolveConfig
from engine.sim.objective import EpisodeMetrics, score, tracking_error, valid_steps
from engine.sim.problem import Problem
from engine.sim.rollout import RolloutBackend

Progress = Callable[[int, int, str], None]


@dataclass
class SolveResult:
    """The executed trajectory (sim frame) and its metrics."""

    mode: str
    ctrl: np.ndarray  # [T, nu] executed position targets
    qpos: np.ndarray  # [T, nq] after each control step
    obj_pos: np.ndarray  # [T, K, 3]
    obj_quat: np.ndarray  # [T, K, 4] w, x, y, z
    e: np.ndarray  # [T] tracking error (nan after the episode ended)
    contact: np.ndarray  # [T] bool: thumb + other finger on a tracked object
    metrics: EpisodeMetrics
    chunks: list[dict] = field(default_factory=list)
    wall_s: float = 0.0

    def summary(self) -> dict:
        d = self.metrics.as_dict()
        d.update(mode=self.mode, wall_s=round(self.wall_s, 3), chunks=self.chunks)
        return d


def _noise_sigma(nu: int, cfg: SolveConfig) -> np.ndarray:
    m = cfg.mpc
    one = np.array([m.noise_pos_m] * 3 + [m.noise_rot_rad] * 3 + [m.noise_joint_rad] * 12)
    return np.tile(one, nu // 18)


def _knot_noise(rng: np.random.Generator, n: int, steps: int, knots: int,
                sigma: np.ndarray) -> np.ndarray:
    """[n, steps, nu] noise: Gaussian at ``knots`` knots over the window, linearly
    interpolated (smooth perturbations); sample 0 is zero (the nominal)."""
    k = min(knots, steps)
    eps = rng.standard_normal((n, k, sigma.size)) * sigma
    eps[0] = 0.0
    if k == 1:
        return np.repeat(eps, steps, axis=1)
    x = np.linspace(0.0, 1.0, steps)
    xk = np.linspace(0.0, 1.0, k)
    idx = np.clip(np.searchsorted(xk, x, side="right") - 1, 0, k - 2)
    a = ((x - xk[idx]) / (xk[idx + 1] - xk[idx]))[None, :, None]
    return eps[:, idx] * (1 - a) + eps[:, idx + 1] * a


def _metrics(problem: Problem, e: np.ndarray, sim_steps: int, cfg: SolveConfig,
             tau: int | None = None) -> EpisodeMetrics:
    C = cfg.objective.c_threshold
    T = problem.reference.steps - 1
    if tau is None:
        tau = int(valid_steps(e[None], C)[0])
    reward = float(np.sum(C - e[:tau]))
    return EpisodeMetrics(T, int(tau), reward, C, int(sim_steps),
                          int(sim_steps) * problem.scene.substeps)


def solve_replay(problem: Problem, backend: RolloutBackend, cfg: SolveConfig,
                 progress: Progress | None = None) -> SolveResult:
    """Roll the reference once from the first frame's state."""
    t0 = time.perf_counter()
    ref = problem.reference
    u = ref.ctrl[1:]
    traj = backend.rollout(problem.scene.initial_state(), u[None])
    e, _, _ = tracking_error(traj.obj_pos, traj.obj_quat, ref.obj_pos[1:], ref.obj_quat[1:],
                             cfg.objective, ref.symmetry)
    m = _metrics(problem, e[0], u.shape[0], cfg)
    if progress:
        progress(u.shape[0], u.shape[0], "replay")
    grip = (traj.thumb_contact & traj.other_contact).any(-1)[0]
    return SolveResult("replay", u, traj.qpos[0], traj.obj_pos[0], traj.obj_quat[0], e[0],
                       grip, m, [dict(start=0, steps=int(u.shape[0]), mode="replay",
                                      tau=m.tau)], time.perf_counter() - t0)


def _dr_initial_states(problem: Problem, state0: np.ndarray, n_dr: int, xy: tuple,
                       rng: np.random.Generator) -> np.ndarray:
    """[n_dr, nstate]: copy 0 is ``state0``; the others shift every free object's
    initial x, y by U(xy) metres (workspace randomisation)."""
    sc = problem.scene
    out = np.repeat(state0[None], n_dr, axis=0)
    if n_dr == 1 or xy == (0.0, 0.0):
        return out
    m = sc.model
    for o in sc.objects:
        if o.joint != "free":
            continue
        adr = m.jnt_qposadr[m.joint(o.name + "_free").id]
        out[1:, 1 + adr:1 + adr + 2] += rng.uniform(*xy, size=(n_dr - 1, 2))
    return out


def solve_mpc(problem: Problem, backend: RolloutBackend, cfg: SolveConfig,
              progress: Progress | None = None) -> SolveResult:
    """Chunked sampling MPC (module docs)."""
    t_start = time.perf_counter()
    sc, ref, mc = problem.scene, problem.reference, cfg.mpc
    obj = cfg.objective
    U_ref = ref.ctrl[1:]
    P, Q = ref.obj_pos[1:], ref.obj_quat[1:]
    T, nu = U_ref.shape
    H, W = cfg.chunk_steps, cfg.chunk_steps * cfg.window_chunks
    n_dr = cfg.domain_randomization.rollouts
    S = mc.samples
    rng = np.random.default_rng(mc.seed)
    sigma = _noise_sigma(nu, cfg)
    z0 = ref.obj_pos[0, :, 2]
    state = sc.initial_state()
    prev = ref.ctrl[0]
    nominal = U_ref.copy()
    variant = np.tile(np.arange(n_dr), S)  # sample i, copy j at i * n_dr + j
    sim0 = 0
    out_ctrl, out_q, out_p, out_quat, out_e, out_c = [], [], [], [], [], []
    chunks: list[dict] = []
    tau_fail = None
    k0 = 0
    while k0 < T:
        w, h = min(W, T - k0), min(H, T - k0)
        U = nominal[k0:k0 + w].copy()
        # workspace offsets move the objects' start only (the first chunk): later chunks
        # start from the executed state, where an object may be in the hand
        xy = cfg.domain_randomization.workspace_xy_m if k0 == 0 else (0.0, 0.0)
        states = _dr_initial_states(problem, state, n_dr, xy, rng)
        best = None
        last_best = -np.inf
        it_done = 0
        for it in range(mc.iterations):
            eps = _knot_noise(rng, S, w, mc.knots, sigma * mc.anneal ** it)
            cand = np.clip(U[None] + eps, sc.ctrl_low, sc.ctrl_high)
            cand_dr = np.repeat(cand, n_dr, axis=0)  # sample i, copy j at i * n_dr + j
            traj = backend.rollout(np.tile(states, (S, 1)), cand_dr, variant)
            sim0 += S * n_dr * w
            s = score(traj, cand_dr, P[k0:k0 + w], Q[k0:k0 + w],
                      U_ref[k0:k0 + w], z0, ref.lift, prev, obj, ref.symmetry)
            total = s.total.reshape(S, n_dr).mean(1)
            tau0 = s.tau.reshape(S, n_dr)[:, 0]
            i = int(np.argmax(total + 1e9 * (tau0 == w)))  # prefer feasible samples
            if best is None or (tau0[i] == w, total[i]) > (best["feasible"], best["total"]):
                best = dict(total=float(total[i]), feasible=bool(tau0[i] == w),
                            ctrl=cand[i], traj=traj.take(int(i * n_dr)), tau=int(tau0[i]),
                            e=s.e[i * n_dr], iteration=it)
            it_done = it + 1
            z = (total - total.max()) / (mc.temperature * (total.std() + 1e-9))
            wgt = np.exp(z)
            wgt /= wgt.sum()
            U = np.einsum("s,stu->tu", wgt, cand)
            if best["feasible"] and best["total"] - last_best <= \
                    mc.early_stop_improvement * max(abs(best["total"]), 1.0):
                break
            last_best = max(last_best, best["total"])
        tr = best["traj"]
        out_ctrl.append(best["ctrl"][:h])
        out_q.append(tr.qpos[0, :h])
        out_p.append(tr.obj_pos[0, :h])
        out_quat.append(tr.obj_quat[0, :h])
        out_e.append(best["e"][:h])
        out_c.append((tr.thumb_contact & tr.other_contact).any(-1)[0, :h])
        chunks.append(dict(start=k0, steps=h, window=w, mode="mpc", iterations=it_done,
                           feasible=best["feasible"], best_iteration=best["iteration"],
                           score=round(best["total"], 4), tau=best["tau"]))
        nominal[k0:k0 + w] = best["ctrl"]
        if progress:
            progress(k0 + h, T, "mpc")
        if best["tau"] < h:
            tau_fail = k0 + best["tau"]
            break
        state = tr.state[0, h - 1]
        prev = best["ctrl"][h - 1]
        k0 += h
    e = np.concatenate(out_e)
    n = len(e)
    pad = T - n

    def _pad(a, fill):
        if pad == 0:
            return a
        return np.concatenate([a, np.full((pad,) + a.shape[1:], fill, dtype=a.dtype)])
    m = _metrics(problem, np.concatenate(out_e), sim0, cfg, tau=tau_fail if tau_fail is not None
                 else int(valid_steps(e[None], obj.c_threshold)[0]))
    return SolveResult("mpc", _pad(np.concatenate(out_ctrl), np.nan),
                       _pad(np.concatenate(out_q), np.nan), _pad(np.concatenate(out_p), np.nan),
                       _pad(np.concatenate(out_quat), np.nan), _pad(e, np.nan),
                       _pad(np.concatenate(out_c), False), m, chunks,
                       time.perf_counter() - t_start)


SOLVERS = {"replay": solve_replay, "mpc": solve_mpc}


def solve(problem: Problem, backend: RolloutBackend, cfg: SolveConfig,
          progress: Progress | None = None, mode: str | None = None) -> SolveResult:
    """Solve with ``mode`` (default ``cfg.mode``)."""
    mode = mode or cfg.mode
    if mode not in SOLVERS:
        raise ValueError(f"unknown solver mode {mode!r}; expected one of {sorted(SOLVERS)}")
    return SOLVERS[mode](problem, backend, cfg, progress)
