"""The paper's objective (appendix "Reward design") and its evaluation metrics.

Tracking error of object k at step t: e_p = ‖p̂ − p‖ (m), e_R = geodesic angle (rad);
e_t = max_k sqrt(λ_p e_p² + λ_R e_R²) over the tracked objects; e_R is taken modulo the
object's symmetry (a bottle's spin about its axis is not observable in a video). A rollout is valid up to
its first step with e_t > C (early termination); r_obj = C − e_t on valid steps.
Optimisation adds: contact bonus (thumb and at least one other finger on a tracked
object), lift λ_z (z_t − z_0) for objects the reference lifts, human-mimic
−(β_x‖x − x_ref‖² + β_R d_R(R, R_ref)² + β_q‖q − q_ref‖²) on the wrist pose and finger
joints, and smoothness −w‖a_t − a_{t−1}‖². Evaluation uses r_obj only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from engine.config import ObjectiveConfig
from engine.robots import XHAND, Embodiment
from engine.twin.symmetry import group_quats

from .rollout import Trajectory


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between unit quaternions (w, x, y, z) [..., 4]."""
    d = np.abs(np.sum(q1 * q2, axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def _z_axis(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw],
                    -1)


def symmetric_angle(q_sim: np.ndarray, q_ref: np.ndarray, symmetry: str) -> np.ndarray:
    """Rotation error (rad) modulo the object's symmetry (:mod:`engine.twin.symmetry`):
    ``"z"`` (a body of revolution: the angle between the z axes — its spin is
    unobservable, and a tracker's estimate of it is noise), a finite group (``"z4"``,
    ``"x2"``, ... : the least geodesic angle over its elements), else the geodesic angle."""
    if symmetry == "z":
        d = np.sum(_z_axis(q_sim) * _z_axis(q_ref), -1)
        return np.arccos(np.clip(d, -1.0, 1.0))
    out = quat_angle(q_sim, q_ref)
    for r in group_quats(symmetry)[1:]:
        out = np.minimum(out, quat_angle(_qmul(q_sim, np.broadcast_to(r, q_sim.shape)), q_ref))
    return out


def tracking_error(obj_pos: np.ndarray, obj_quat: np.ndarray, ref_pos: np.ndarray,
                   ref_quat: np.ndarray, cfg: ObjectiveConfig,
                   symmetry: list[str] | None = None) -> tuple[np.ndarray, ...]:
    """``(e [B,T], e_p [B,T,K], e_R [B,T,K])`` for simulated [B,T,K,·] vs reference
    [T,K,·] object poses (sim frame); ``symmetry`` per object (see
    :func:`symmetric_angle`; default none)."""
    ep = np.linalg.norm(obj_pos - ref_pos[None], axis=-1)
    K = obj_pos.shape[-2]
    sym = symmetry or ["none"] * K
    eR = np.stack([symmetric_angle(obj_quat[..., k, :], np.broadcast_to(
        ref_quat[None, :, k, :], obj_quat[..., k, :].shape), sym[k]) for k in range(K)], -1)
    e = np.sqrt(cfg.lambda_p_per_m2 * ep ** 2 + cfg.lambda_r_per_rad2 * eR ** 2).max(-1)
    return e, ep, eR


def valid_steps(e: np.ndarray, c: float) -> np.ndarray:
    """τ [B]: steps before the first e_t > C (= T when never terminated); a non-finite
    e_t (an unstable rollout) terminates too."""
    bad = ~(e <= c)
    return np.where(bad.any(-1), bad.argmax(-1), e.shape[-1])


@dataclass
class Score:
    """Per-sample objective over a window: ``total`` [B] (optimised), ``r_obj`` [B]
    (evaluation reward sum over valid steps), ``tau`` [B] valid steps, ``e`` [B,T]."""

    total: np.ndarray
    r_obj: np.ndarray
    tau: np.ndarray
    e: np.ndarray
    contact_steps: np.ndarray


def score(traj: Trajectory, ctrl: np.ndarray, ref_pos: np.ndarray, ref_quat: np.ndarray,
          ref_ctrl: np.ndarray, z0: np.ndarray, lift: np.ndarray, prev_ctrl: np.ndarray,
          cfg: ObjectiveConfig, symmetry: list[str] | None = None,
          robot: Embodiment = XHAND) -> Score:
    """Score rollouts ``traj`` of controls ``ctrl`` [B,T,nu] against the window's object
    reference [T,K,·] and control reference ``ref_ctrl`` [T,nu]. ``z0`` [K]: the objects'
    initial heights (lift term for objects with ``lift``); ``prev_ctrl`` [nu]: the last
    executed control (smoothness at the window's first step); ``robot``: whose joints
    lead ``qpos`` (the mimic terms read its wrist and finger groups)."""
    C = cfg.c_threshold
    e, _, _ = tracking_error(traj.obj_pos, traj.obj_quat, ref_pos, ref_quat, cfg, symmetry)
    # a step whose state is not finite (the simulation went unstable: MuJoCo's rollout
    # leaves NaN) terminates the sample there; the terms below then see finite values only
    finite = (np.isfinite(traj.qpos).all(-1) & np.isfinite(traj.obj_pos).all((-1, -2))
              & np.isfinite(traj.obj_quat).all((-1, -2)))
    e = np.where(finite, e, np.inf)
    B, T = e.shape
    tau = valid_steps(e, C)
    alive = np.arange(T)[None] < tau[:, None]
    r = C - e
    grip = (traj.thumb_contact & traj.other_contact).any(-1)
    r = r + cfg.contact_bonus * grip
    if lift.any() and cfg.lift_weight_per_m > 0:
        dz = traj.obj_pos[..., 2] - z0[None, None]
        r = r + cfg.lift_weight_per_m * (dz * lift[None, None]).sum(-1)
    g = robot.groups
    pos, rot, fing = g["wrist_pos"], g["wrist_rot"], g["fingers"]
    q = np.where(finite[..., None], traj.qpos[..., :robot.nq], 0.0)
    if cfg.mimic_pos_weight_per_m2 or cfg.mimic_joint_weight_per_rad2 or \
            cfg.mimic_rot_weight_per_rad2:
        r = r - cfg.mimic_pos_weight_per_m2 * np.sum((q[..., pos] - ref_ctrl[None, :, pos]) ** 2,
                                                     -1)
        r = r - cfg.mimic_joint_weight_per_rad2 * np.sum(
            (q[..., fing] - ref_ctrl[None, :, fing]) ** 2, -1)
        if cfg.mimic_rot_weight_per_rad2:
            Rq = Rotation.from_euler("XYZ", q[..., rot].reshape(-1, 3))
            Rr = Rotation.from_euler("XYZ", np.broadcast_to(ref_ctrl[None, :, rot],
                                                            q[..., rot].shape).reshape(-1, 3))
            ang = (Rq.inv() * Rr).magnitude().reshape(B, T)
            r = r - cfg.mimic_rot_weight_per_rad2 * ang ** 2
    if cfg.smoothness_weight_per_rad2:
        da = np.diff(np.concatenate([np.broadcast_to(prev_ctrl, (B, 1, ctrl.shape[-1])), ctrl],
                                    axis=1), axis=1)
        r = r - cfg.smoothness_weight_per_rad2 * np.sum(da ** 2, -1)
    total = np.where(alive, r, 0.0).sum(-1)
    r_obj = np.where(alive, C - e, 0.0).sum(-1)
    return Score(total, r_obj, tau, e, np.where(alive, grip, False).sum(-1))


@dataclass
class EpisodeMetrics:
    """One solved episode: τ valid steps of T, evaluation reward R, simulator steps M."""

    steps: int  # T: reference horizon (control steps)
    tau: int
    reward: float  # R = Σ_{t<τ} (C − e_t)
    c: float
    sim_steps: int  # M: every control step simulated (samples, DR copies, rejected ones)
    physics_steps: int

    @property
    def success(self) -> bool:
        return self.tau == self.steps

    def as_dict(self) -> dict:
        return dict(success=self.success, sr=float(self.success), tau=self.tau,
                    steps=self.steps, step=self.tau / self.steps,
                    reward=self.reward / (self.c * self.steps), reward_sum=self.reward,
                    cost=(self.sim_steps / self.steps) if self.success else None,
                    sim_steps=self.sim_steps, physics_steps=self.physics_steps)


def aggregate(episodes: list[EpisodeMetrics]) -> dict:
    """The appendix's SR, Step, Reward (means over episodes) and Cost (Σ M / Σ T over
    successful episodes; ``None`` when none succeeded)."""
    n = len(episodes)
    if n == 0:
        return dict(sr=None, step=None, reward=None, cost=None, episodes=0)
    ok = [m for m in episodes if m.success]
    return dict(sr=sum(m.success for m in episodes) / n,
                step=float(np.mean([m.tau / m.steps for m in episodes])),
                reward=float(np.mean([m.reward / (m.c * m.steps) for m in episodes])),
                cost=(sum(m.sim_steps for m in ok) / sum(m.steps for m in ok)) if ok else None,
                episodes=n, successes=len(ok))
