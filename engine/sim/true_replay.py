"""Success judged against the truth: a solution's controls replayed open loop in a fresh
CPU simulator and scored against the synthetic world's true object trajectory.

The solver scores itself against the twin's object reference, inside its own rollouts
(chunked, float32 on MJX). This module does not read any of that bookkeeping (reward
arrays, τ, success flag): it

1. compiles the scene again from the stage artifacts (:func:`engine.sim.load_problem`:
   a new ``MjModel``, float64, the nominal model — no domain randomisation);
2. puts the robot at the first reference frame, at rest (``mjSTATE_FULLPHYSICS``);
3. rolls the stored controls ``ctrl`` [T,nu] once with ``mujoco.rollout.rollout``, each
   held for ``substeps`` physics steps (zero-order hold), so control step k ends at
   physics step (k+1)·S − 1 and is compared with video frame k+1 (the solver's time
   indexing, engine/solve/solver.py);
4. reads the tracked objects' body poses from the state after each control step
   (``mj_kinematics`` on the stored qpos, not the scene's pose sensors);
5. scores them with its own implementation of the paper's metric (appendix
   "Evaluation": e_t = max_k sqrt(λ_p e_p² + λ_R e_R²), e_R modulo the object's
   rotational symmetry as the solver does; τ = steps before the first e_t > C;
   R = Σ_{t<τ} (C − e_t)) against ``<episode>/gt/object_poses.npz`` moved into the
   simulator frame with the twin's ``T_sim_world`` (a frame convention — the robot base
   placement — not an estimate of the objects).

The truth is used for scoring only; nothing here feeds back into a solve. For diagnosis
the same replay is also scored against the twin's reference (``tau_ref``): where it matches
the solver's τ but the true τ differs, the reference is not the truth. On the CPU backend
the solver's bookkeeping is one execution of its controls — it carries the constraint
solver's warm start across every restart and reads the poses at the end of each control
step (engine/sim/rollout.py) — so this replay reproduces its object trajectory bit for bit
and ``tau_ref`` is the solver's τ (tests/test_true_replay.py). Where it is not, the replay
departs from the solver's rollouts: on a GPU backend, float32 and another implementation
amplified by contact; on the CPU, a solve made before solve stage version 4, whose two
book-keeping faults the other diagnosis fields replay: ``tau_ref_lag`` (poses read one
physics step before the end of each control step, where its pose sensors read them — a
position-stage sensor is evaluated before the step's integration) and
``tau_ref_chunked`` (that, restarted at its chunk starts with a zero warm start).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from scipy.spatial.transform import Rotation

from engine.config import EngineConfig, ObjectiveConfig
from engine.episode import read_episode

from engine.twin.symmetry import rotation_angle_sym

from .problem import load_problem
from .scene import SceneError

FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass
class TrueScore:
    """The truth-scored replay of one solution. ``steps`` T (reference control steps),
    ``executed`` the finite control steps replayed (< T when the solve ended early),
    ``tau`` valid steps against the truth, ``reward_sum`` R = Σ_{t<τ} (C − e_t), ``e``
    [executed] e_t vs the truth, ``tau_ref`` / ``e_ref`` the same replay vs the twin's
    reference (``tau_ref_lag``: read one physics step early, as the solver's pose sensors
    are; ``tau_ref_chunked``: that, restarted at the solver's chunk starts), ``obj_pos``
    [executed,K,3] / ``obj_quat`` [executed,K,4] (w, x, y, z) the replayed object poses
    (sim frame), ``ref_truth_pos_m`` / ``ref_truth_rot_rad`` the largest gap between the
    twin's reference and the truth over frames 1..T."""

    steps: int
    executed: int
    tau: int
    reward_sum: float
    c: float
    e: np.ndarray
    tau_ref: int
    e_ref: np.ndarray
    tau_ref_lag: int
    tau_ref_chunked: int | None
    obj_pos: np.ndarray
    obj_quat: np.ndarray
    objects: list[str]
    ref_truth_pos_m: float
    ref_truth_rot_rad: float

    @property
    def success(self) -> bool:
        return self.tau == self.steps

    def as_dict(self) -> dict:
        """The ``true_*`` metrics (the paper's SR / Step / Reward of one episode) and the
        diagnosis fields."""
        return dict(true_success=self.success, true_sr=float(self.success),
                    true_tau=self.tau, true_step=self.tau / self.steps,
                    true_reward=self.reward_sum / (self.c * self.steps),
                    true_reward_sum=round(self.reward_sum, 6), replay_executed=self.executed,
                    replay_ref_tau=self.tau_ref, replay_ref_tau_lag=self.tau_ref_lag,
                    replay_ref_tau_chunked=self.tau_ref_chunked,
                    ref_truth_pos_m=round(self.ref_truth_pos_m, 6),
                    ref_truth_rot_rad=round(self.ref_truth_rot_rad, 6))


def _rotation_error(R_sim: np.ndarray, R_true: np.ndarray, symmetry: str) -> np.ndarray:
    """Angle (rad) between rotation matrices [...,3,3] modulo ``symmetry``
    (:func:`engine.twin.symmetry.rotation_angle_sym`: ``"z"`` the angle between the z axes,
    a finite group the least geodesic angle over its elements)."""
    return rotation_angle_sym(R_sim, R_true, symmetry)


def score_poses(pos: np.ndarray, quat: np.ndarray, true_pos: np.ndarray,
                true_rot: np.ndarray, symmetry: list[str], cfg: ObjectiveConfig
                ) -> tuple[np.ndarray, int, float]:
    """``(e [n], τ, R)`` of simulated poses ``pos`` [n,K,3], ``quat`` [n,K,4] (w, x, y, z)
    against ``true_pos`` [n,K,3], ``true_rot`` [n,K,3,3] (sim frame): the paper's
    e_t, valid steps and accumulated evaluation reward Σ_{t<τ} (C − e_t)."""
    C = cfg.c_threshold
    n, K = pos.shape[:2]
    if n == 0:
        return np.zeros(0), 0, 0.0
    # an unstable replay (non-finite or degenerate poses) terminates where it happens
    finite = (np.isfinite(pos).all((-1, -2)) & np.isfinite(quat).all((-1, -2))
              & (np.linalg.norm(np.nan_to_num(quat), axis=-1) > 1e-9).all(-1))
    quat = np.where(finite[:, None, None], quat, np.array([1.0, 0.0, 0.0, 0.0]))
    R_sim = Rotation.from_quat(quat.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_matrix()
    R_sim = R_sim.reshape(n, K, 3, 3)
    ep = np.linalg.norm(pos - true_pos, axis=-1)
    eR = np.stack([_rotation_error(R_sim[:, k], true_rot[:, k], symmetry[k])
                   for k in range(K)], axis=-1)
    e = np.sqrt(cfg.lambda_p_per_m2 * ep ** 2 + cfg.lambda_r_per_rad2 * eR ** 2).max(-1)
    e = np.where(finite, e, np.inf)
    over = np.flatnonzero(~(e <= C))
    tau = int(over[0]) if over.size else n
    return e, tau, float(np.sum(C - e[:tau]))


def true_object_poses(episode_dir: str | Path, names: list[str], T_sim_world: np.ndarray
                      ) -> np.ndarray:
    """[N,K,4,4] the true ``T_sim_obj`` of objects ``names`` per video frame, from
    ``<episode>/gt/object_poses.npz`` (world frame) and the twin's ``T_sim_world``."""
    ep = read_episode(episode_dir, validate=False)
    try:
        gt = ep.gt_object_poses()
    finally:
        ep.close()
    where = Path(episode_dir) / "gt" / "object_poses.npz"
    if gt is None:
        raise SceneError(f"{where}: missing — the true replay needs a synthetic episode's "
                         "ground-truth object poses")
    missing = [k for k in names if k not in gt]
    if missing:
        raise SceneError(f"{where}: no true poses for {missing} (has {sorted(gt)})")
    return np.stack([T_sim_world[None] @ np.asarray(gt[k], np.float64) for k in names], 1)


def replay_open_loop(model: mujoco.MjModel, qpos0: np.ndarray, ctrl: np.ndarray,
                     substeps: int, restarts: list[int] | tuple[int, ...] = ()) -> np.ndarray:
    """Roll ``ctrl`` [n,nu] (position targets, each held ``substeps`` physics steps) once
    from ``qpos0`` at rest (ctrl = the robot's first ``nu`` joints) with a fresh
    ``MjData`` on one thread (float64); the full physics state at the start and after
    every physics step [n·substeps + 1, nstate] (row j: after j physics steps; row
    (k+1)·substeps ends control step k, at time (k+1)/fps).
    ``restarts`` (control steps; diagnosis only) starts a new rollout there from the last
    state, as the solver's chunk loop does: the constraint solver's warm start
    (``qacc_warmstart``, not part of ``mjSTATE_FULLPHYSICS``) begins at zero again."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos0
    d.ctrl[:] = qpos0[:model.nu]
    mujoco.mj_forward(model, d)
    s0 = np.empty(mujoco.mj_stateSize(model, FULLPHYSICS))
    mujoco.mj_getState(model, d, s0, FULLPHYSICS)
    n = len(ctrl)
    if n == 0:
        return s0[None]
    u = np.repeat(np.asarray(ctrl, np.float64), substeps, axis=0)
    cuts = [0, *sorted({int(k) for k in restarts if 0 < k < n}), n]
    parts, s = [], s0
    for a, b in zip(cuts[:-1], cuts[1:]):
        st, _ = mj_rollout.rollout(model, d, s[None], u[None, a * substeps:b * substeps])
        parts.append(st[0])
        s = st[0, -1]
    state = np.concatenate([s0[None], *parts])
    dt = model.opt.timestep
    if not np.allclose(state[:, 0] - s0[0], dt * np.arange(n * substeps + 1), atol=1e-9):
        raise RuntimeError("replay timing: the rollout's states are not one per physics step")
    return state


def body_poses(model: mujoco.MjModel, states: np.ndarray, bodies: list[str]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Poses of ``bodies`` at each full physics state [n,nstate] (``mj_kinematics`` on its
    qpos): positions [n,K,3] and quaternions [n,K,4] (w, x, y, z), sim frame."""
    d = mujoco.MjData(model)
    ids = [model.body(b).id for b in bodies]
    pos = np.empty((len(states), len(ids), 3))
    quat = np.empty((len(states), len(ids), 4))
    for t, s in enumerate(states):
        mujoco.mj_setState(model, d, s, FULLPHYSICS)
        mujoco.mj_kinematics(model, d)
        pos[t] = d.xpos[ids]
        quat[t] = d.xquat[ids]
    return pos, quat


def _mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices [...,3,3] of quaternions [...,4] (w, x, y, z)."""
    R = Rotation.from_quat(quat.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_matrix()
    return R.reshape(*quat.shape[:-1], 3, 3)


def true_replay(episode_dir: str | Path, twin_dir: str | Path, retarget_dir: str | Path,
                ctrl: np.ndarray, cfg: EngineConfig | None = None,
                max_steps: int | None = None,
                chunk_starts: list[int] | None = None) -> TrueScore:
    """Replay a solution's controls ``ctrl`` [T,nu] (NaN rows after an early end are
    dropped) open loop in a freshly compiled scene and score it against the episode's
    true object trajectory (module docs). ``cfg`` and ``max_steps`` as the solve had
    them (the scene, the thresholds C, λ_p, λ_R, the horizon). ``chunk_starts`` (the
    solver's committed chunk starts, control steps; diagnosis only) adds
    ``tau_ref_chunked``: the replay restarted there, read as the solver's sensors read,
    against the twin's reference — what the solver's own CPU rollouts give."""
    cfg = cfg or EngineConfig()
    obj = cfg.solve.objective
    pb = load_problem(episode_dir, twin_dir, retarget_dir, cfg, max_steps=max_steps)
    sc, ref = pb.scene, pb.reference
    T = ref.steps - 1
    ctrl = np.asarray(ctrl, np.float64)
    if ctrl.ndim != 2 or ctrl.shape[1] != sc.model.nu or len(ctrl) > T:
        raise SceneError(f"controls of shape {ctrl.shape} do not fit the scene of "
                         f"{episode_dir}: expected at most [{T}, {sc.model.nu}]")
    finite = np.isfinite(ctrl).all(1)
    n = len(ctrl) if finite.all() else int(np.argmin(finite))
    names, sym = sc.tracked, ref.symmetry
    truth = true_object_poses(episode_dir, names, pb.T_sim_world)
    if len(truth) < T + 1:
        raise SceneError(f"{Path(episode_dir) / 'gt' / 'object_poses.npz'}: {len(truth)} "
                         f"frames, the reference has {T + 1}")
    S = sc.substeps
    states = replay_open_loop(sc.model, sc.qpos0, ctrl[:n], S)
    pos, quat = body_poses(sc.model, states[S::S], names)
    # control step k is scored against frame k + 1 (the robot starts at frame 0)
    e, tau, reward = score_poses(pos, quat, truth[1:n + 1, :, :3, 3],
                                 truth[1:n + 1, :, :3, :3], sym, obj)
    # diagnosis: the same replay against the twin's reference, read at the end of each
    # control step and, as the solver's pose sensors are, one physics step earlier (a
    # position-stage sensor is evaluated before the step's integration)
    rp, rR = ref.obj_pos[1:n + 1], _mat(ref.obj_quat[1:n + 1])
    e_ref, tau_ref, _ = score_poses(pos, quat, rp, rR, sym, obj)
    lag = states[S - 1:-1:S]
    tau_lag = score_poses(*body_poses(sc.model, lag, names), rp, rR, sym, obj)[1]
    tau_chunked = None
    if chunk_starts is not None:
        st = replay_open_loop(sc.model, sc.qpos0, ctrl[:n], S, chunk_starts)
        tau_chunked = score_poses(*body_poses(sc.model, st[S - 1:-1:S], names), rp, rR,
                                  sym, obj)[1]
    # the twin's reference against the truth over the whole horizon (modulo symmetry)
    gap_p = np.linalg.norm(ref.obj_pos[1:] - truth[1:T + 1, :, :3, 3], axis=-1)
    R_ref = _mat(ref.obj_quat[1:])
    gap_R = np.stack([_rotation_error(R_ref[:, k], truth[1:T + 1, k, :3, :3], sym[k])
                      for k in range(len(names))], -1)
    return TrueScore(T, n, tau, reward, obj.c_threshold, e, tau_ref, e_ref, tau_lag,
                     tau_chunked, pos, quat, list(names),
                     float(gap_p.max()) if T else 0.0, float(gap_R.max()) if T else 0.0)


def disagreement(solver_tau: int, ts: TrueScore, backend: str = "cpu") -> str | None:
    """Why the truth-scored replay's τ differs from the solver's (None when equal), from
    the diagnosis fields of ``ts`` — the first that reproduces the solver's τ. ``backend``
    the rollout backend the solve ran on: on ``cpu`` the replay reproduces the solver's
    rollouts exactly (module docs), so the only expected cause is the reference; the lag
    and restart diagnoses name solves made before solve stage version 4."""
    if ts.tau == solver_tau:
        return None
    if ts.tau_ref == solver_tau:
        return (f"reference is not the truth (the twin's reference is up to "
                f"{ts.ref_truth_pos_m * 1000:.1f} mm / {ts.ref_truth_rot_rad:.3f} rad off)")
    old = "a solve made before solve stage version 4: "
    if ts.tau_ref_lag == solver_tau:
        return old + ("its pose sensors read one physics step before the end of the "
                      "control step")
    if ts.tau_ref_chunked == solver_tau:
        return old + ("it restarted its rollouts at chunk boundaries with a zero "
                      "constraint warm start, amplified by contact")
    if backend == "cpu":
        return ("the replay departs from the solver's CPU rollouts, which it should "
                "reproduce bit for bit (a bug, or the solver's state differs: another "
                "model, domain randomisation on the executed copy)")
    return (f"the replay departs from the solver's {backend} rollouts (float32 and another "
            "implementation of the physics, amplified by contact)")
