"""Human hand keypoints → robot hand reference joint trajectory ``q_ref`` with mink.

The robot is any :class:`engine.robots.Embodiment` (default the XHand): its tip sites, the
human landmarks they follow, the fingers that calibrate the scale, the self-collision pairs
and the open posture all come from it.

Per frame t (paper, "Human-Centric Retargeting"):

    q_t* = argmin_q  L_tip(q; t) + λ_w L_wrist(q; t) + posture regulariser
           s.t. joint limits, finger self-collision avoidance.

- ``L_wrist``: a mink ``FrameTask`` on the robot hand frame (``<prefix>base`` body, the
  floating wrist) toward ``T_world_wrist_human · T(offset)``; orientation cost λ_w
  (``wrist_orientation_weight``), position cost ``wrist_position_cost``.
- ``L_tip``: one ``RelativeFrameTask`` per fingertip site, rooted at the robot hand frame,
  toward the scaled human fingertip position in the human hand frame:
  ``p_hand_tip_target = s · R_world_wrist_humanᵀ (p_world_tip − p_world_wrist)`` (position
  only). Both hand frames share the convention x distal, z dorsal, origin at the wrist.
- posture: a ``PostureTask`` toward the embodiment's ``open_pose`` on the finger joints only
  (wrist cost 0).
- limits: ``ConfigurationLimit`` and a ``CollisionAvoidanceLimit`` over the embodiment's
  finger pairs (XHand: thumb vs index/middle/ring/pinky links, neighbouring distal links,
  distal links vs palm).

Each frame is warm-started from the previous solution (fingers) with the wrist joints
seeded from the target wrist pose (Euler angles unwrapped toward the previous frame), then
``ik_iterations`` steps of ``mink.solve_ik`` are integrated with step ``dt_s``.

Scale ``s`` (human → robot): median over confident frames and over the embodiment's
``scale_fingers`` (XHand: index, middle, ring, pinky) of ``L_robot,k / L_human,k(t)``, where
``L_human,k(t)`` is the
length of the polyline wrist → MCP → PIP → DIP → tip (flexion-invariant: the wrist → tip
distance of the straightened finger) and ``L_robot,k`` the wrist → tip-site distance of the
robot at the flat open pose (all finger joints 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mink
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from engine.config import RetargetConfig
from engine.errors import EgoEngineError
from engine.robots import WRIST_JOINTS, XHAND, Embodiment, wrist_qpos
from engine.robots.xhand import FINGERS
from engine.twin.track_filter import fill_pose_gaps

#: MediaPipe landmark indices of the XHand's fingertips, thumb to pinky (its tip-site
#: order; another hand: ``Embodiment.tip_landmarks``).
TIP_LANDMARKS = XHAND.tip_landmarks
#: Landmark chains wrist → MCP → PIP → DIP → tip of index..pinky (the XHand's scale
#: calibration; another hand: ``Embodiment.scale_chains``).
FINGER_CHAINS = XHAND.scale_chains


class RetargetError(EgoEngineError, ValueError):
    """The human tracks cannot be retargeted (too long a gap, no tracked frame, bad input)."""


@dataclass
class RetargetResult:
    """Retargeted trajectory of one hand. World frame, metres, radians.

    ``q_ref`` [N,nq]: 6 wrist joints (x, y, z, roll, pitch, yaw) then the robot's finger
    joints (``robot``'s order). ``tip_pos_m`` / ``tip_target_m`` [N,F,3]: robot fingertip
    sites and their targets (the robot's ``fingers``, thumb first); ``palm_pos_m`` [N,3]:
    robot palm site; ``tip_err_m`` [N,F] = |tip − target|; ``wrist_rot_err_rad`` [N]: robot vs human wrist
    orientation; ``scale``: human → robot; ``gaps``: interpolated runs (first, last) of
    frames (inclusive); ``tracked`` [N]: frames with a valid observation;
    ``collision_backoffs``: frames whose IK step was shortened to stay collision-free.
    """

    side: str
    q_ref: np.ndarray
    joint_names: list[str]
    tip_pos_m: np.ndarray
    tip_target_m: np.ndarray
    palm_pos_m: np.ndarray
    tip_err_m: np.ndarray
    wrist_rot_err_rad: np.ndarray
    scale: float
    gaps: list[tuple[int, int]] = field(default_factory=list)
    tracked: np.ndarray | None = None
    collision_backoffs: int = 0
    robot: str = "xhand"


# ----------------------------------------------------------------------- the robot model


@dataclass
class HandModel:
    """A standalone robot hand (no floor) for IK: model, names, self-collision geom pairs."""

    side: str
    model: mujoco.MjModel
    prefix: str
    base: str
    palm_site: str
    tip_sites: list[str]
    collision_pairs: list[tuple[list[str], list[str]]]
    joint_lower: np.ndarray  # [nq] (wrist: -inf)
    joint_upper: np.ndarray  # [nq] (wrist: +inf)
    robot_finger_lengths_m: np.ndarray  # [S] wrist → tip at zero joints, scale_fingers
    robot: Embodiment = XHAND


def self_collision_pairs(prefix: str, robot: Embodiment = XHAND
                         ) -> list[tuple[list[str], list[str]]]:
    """Finger geom pairs kept apart by the IK (mink ``geom_pairs`` format)."""
    return robot.collision_pairs(prefix)


def build_hand_model(side: str, robot: Embodiment = XHAND) -> HandModel:
    """Compile a standalone ``robot`` hand of ``side`` for retargeting (wrist at the world
    origin)."""
    if side not in ("left", "right"):
        raise RetargetError(f"side must be 'left' or 'right', got {side!r}")
    spec = mujoco.MjSpec()
    names = robot.build(spec, side=side, pos=(0.0, 0.0, 0.0), gravcomp=False)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # qpos0: wrist at origin, identity, fingers at 0
    tips = {f: data.site(s).xpos.copy() for f, s in zip(robot.fingers, names.tip_sites)}
    lengths = np.array([np.linalg.norm(tips[f]) for f in robot.scale_fingers])
    return HandModel(side, model, names.prefix, names.base, names.palm_site, names.tip_sites,
                     robot.collision_pairs(names.prefix), robot.lower, robot.upper, lengths,
                     robot)


# --------------------------------------------------------------------------- helpers


def human_finger_lengths(keypoints: np.ndarray,
                         chains: tuple[tuple[int, ...], ...] = FINGER_CHAINS) -> np.ndarray:
    """[...,S] polyline lengths wrist → MCP → PIP → DIP → tip of the landmark ``chains``
    (default index..pinky) (m)."""
    out = []
    for chain in chains:
        seg = np.diff(keypoints[..., list(chain), :], axis=-2)
        out.append(np.linalg.norm(seg, axis=-1).sum(-1))
    return np.stack(out, axis=-1)


def calibrate_scale(keypoints: np.ndarray, tracked: np.ndarray, hand: HandModel) -> float:
    """Median over tracked frames and the robot's scale fingers of L_robot / L_human (see
    module doc)."""
    lengths = human_finger_lengths(keypoints[tracked], hand.robot.scale_chains)
    ratios = hand.robot_finger_lengths_m[None, :] / np.maximum(lengths, 1e-6)
    return float(np.median(ratios))


def _valid_frames(keypoints: np.ndarray, wrist_pose: np.ndarray,
                  confidence: np.ndarray) -> np.ndarray:
    """Frames with confidence ≥ 0 and finite keypoints and wrist pose."""
    conf = np.asarray(confidence, dtype=float)
    ok = np.isfinite(conf) & (conf >= 0)
    ok &= np.isfinite(keypoints).all(axis=(1, 2))
    ok &= np.isfinite(wrist_pose).all(axis=(1, 2))
    return ok


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) inclusive index runs where ``mask`` is True."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def fill_gaps(keypoints: np.ndarray, wrist_pose: np.ndarray, confidence: np.ndarray,
              max_gap_frames: int, side: str = "right"
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Interpolate missing frames: keypoints and wrist position linearly, wrist rotation by
    slerp; leading / trailing gaps hold the nearest tracked frame.

    Returns (keypoints [N,21,3], wrist_pose [N,4,4], tracked [N] bool, gaps). Raises
    ``RetargetError`` for a gap longer than ``max_gap_frames`` or no tracked frame.
    """
    kp = np.array(keypoints, dtype=float)
    W = np.array(wrist_pose, dtype=float)
    tracked = _valid_frames(kp, W, confidence)
    n = len(kp)
    if not tracked.any():
        raise RetargetError(f"no tracked frames for the {side} hand")
    gaps = _runs(~tracked)
    long = [(a, b) for a, b in gaps if b - a + 1 > max_gap_frames]
    if long:
        desc = ", ".join(f"{a}-{b} ({b - a + 1} frames)" for a, b in long)
        raise RetargetError(f"the {side} hand is missing for longer than retarget."
                            f"max_gap_frames={max_gap_frames} in frames {desc}")
    if not gaps:
        return kp, W, tracked, gaps
    good = np.flatnonzero(tracked)
    bad = np.flatnonzero(~tracked)
    t = np.arange(n, dtype=float)
    flat = kp.reshape(n, -1)
    for c in range(flat.shape[1]):
        flat[bad, c] = np.interp(t[bad], good, flat[good, c])
    W[:] = fill_pose_gaps(W, tracked)
    return flat.reshape(kp.shape), W, tracked, gaps


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def unwrapped_wrist_q(T_world_wrist: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
    """Wrist joint values of ``T_world_wrist``, the Euler branch closest to ``prev``."""
    q = wrist_qpos(T_world_wrist[:3, 3], T_world_wrist[:3, :3])
    if prev is None:
        return q
    a = q[3:]
    alt = np.array([a[0] + np.pi, np.pi - a[1], a[2] + np.pi])  # same rotation, other branch
    best = None
    for cand in (a, alt):
        c = prev[3:] + _wrap(cand - prev[3:])
        if best is None or np.abs(c - prev[3:]).max() < np.abs(best - prev[3:]).max():
            best = c
    q[3:] = best
    return q


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotation matrices [...,3,3]."""
    tr = np.einsum("...ij,...ij->...", Ra, Rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def _penetrating(conf: mink.Configuration, q: np.ndarray) -> bool:
    """Whether two robot hand geoms interpenetrate at ``q`` (the model holds only the hand)."""
    conf.update(q)
    mujoco.mj_collision(conf.model, conf.data)
    return any(conf.data.contact[i].dist < 0 for i in range(conf.data.ncon))


def _back_off(conf: mink.Configuration, q_prev: np.ndarray, q_new: np.ndarray,
              steps: int = 8) -> np.ndarray:
    """Largest fraction of the finger step q_prev → q_new (bisection) that stays free of
    self-penetration; the wrist joints keep their new values (they cannot cause any).

    mink's CollisionAvoidanceLimit keeps pairs apart but cannot push an already
    penetrating pair out (its normal flips), so a linearisation overshoot is undone here.
    """
    lo, hi = 0.0, 1.0
    q = q_new.copy()
    f = slice(len(WRIST_JOINTS), len(q))  # the finger joints (the wrist comes first)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        q[f] = q_prev[f] + mid * (q_new[f] - q_prev[f])
        if _penetrating(conf, q):
            hi = mid
        else:
            lo = mid
    q[f] = q_prev[f] + lo * (q_new[f] - q_prev[f])
    return q


# --------------------------------------------------------------------------- retarget


def retarget_hand(keypoints: np.ndarray, wrist_pose: np.ndarray, confidence: np.ndarray,
                  side: str, cfg: RetargetConfig | None = None,
                  hand: HandModel | None = None,
                  robot: Embodiment | None = None) -> RetargetResult:
    """Retarget one human hand to ``robot`` (default: ``hand``'s robot, else the XHand).

    keypoints [N,21,3] (world, m, MediaPipe order), wrist_pose [N,4,4] ``T_world_wrist``
    (x distal, z dorsal), confidence [N] (−1 = missing). Returns a ``RetargetResult``.
    """
    cfg = cfg or RetargetConfig()
    keypoints = np.asarray(keypoints, dtype=float)
    wrist_pose = np.asarray(wrist_pose, dtype=float)
    confidence = np.asarray(confidence, dtype=float).reshape(-1)
    n = len(keypoints)
    if keypoints.shape != (n, 21, 3) or wrist_pose.shape != (n, 4, 4) or len(confidence) != n:
        raise RetargetError(f"expected keypoints [N,21,3], wrist_pose [N,4,4], confidence [N];"
                            f" got {keypoints.shape}, {wrist_pose.shape}, {confidence.shape}")
    if n == 0:
        raise RetargetError(f"no tracked frames for the {side} hand")
    hand = hand or build_hand_model(side, robot or XHAND)
    if hand.side != side:
        raise RetargetError(f"hand model is {hand.side!r}, asked for {side!r}")
    if robot is not None and hand.robot.name != robot.name:
        raise RetargetError(f"hand model is the {hand.robot.name}, asked for {robot.name}")
    rob = hand.robot
    fingers = rob.group("fingers")
    kp, W, tracked, gaps = fill_gaps(keypoints, wrist_pose, confidence, cfg.max_gap_frames,
                                     side)
    scale = calibrate_scale(kp, tracked, hand)

    # targets: robot wrist pose (world) and fingertips in the hand frame
    offset = np.eye(4)
    offset[:3, 3] = cfg.wrist_offset_m
    T_target = W @ offset  # T_world_robotwrist
    rel = kp[:, list(rob.tip_landmarks)] - W[:, None, :3, 3]
    tips_hand = scale * np.einsum("nji,nkj->nki", W[:, :3, :3], rel)  # R^T (p - o), [N,F,3]
    tip_target_world = (np.einsum("nij,nkj->nki", T_target[:, :3, :3], tips_hand)
                        + T_target[:, None, :3, 3])

    model = hand.model
    conf = mink.Configuration(model)
    wrist_task = mink.FrameTask(hand.base, "body", position_cost=cfg.wrist_position_cost,
                                orientation_cost=cfg.wrist_orientation_weight,
                                lm_damping=1e-3)
    tip_tasks = [mink.RelativeFrameTask(s, "site", hand.base, "body",
                                        position_cost=cfg.tip_position_cost,
                                        orientation_cost=0.0, lm_damping=1e-3)
                 for s in hand.tip_sites]
    posture_cost = np.zeros(model.nv)
    posture_cost[fingers] = cfg.posture_cost
    posture = mink.PostureTask(model, cost=posture_cost)
    q_post = np.zeros(model.nq)
    q_post[fingers] = rob.open_q
    posture.set_target(q_post)
    tasks = [wrist_task, *tip_tasks] + ([posture] if cfg.posture_cost > 0 else [])
    limits = [mink.ConfigurationLimit(model),
              mink.CollisionAvoidanceLimit(
                  model, hand.collision_pairs,
                  minimum_distance_from_collisions=cfg.collision_min_distance_m,
                  collision_detection_distance=cfg.collision_detection_distance_m)]

    q_ref = np.zeros((n, rob.nq))
    tip_pos = np.zeros((n, len(rob.fingers), 3))
    palm_pos = np.zeros((n, 3))
    q = np.zeros(model.nq)
    q[fingers] = rob.open_q
    q_open = q.copy()  # collision-free start of the finger joints
    prev_wrist = None
    n_backoff = 0
    tip_ids = [model.site(s).id for s in hand.tip_sites]
    palm_id = model.site(hand.palm_site).id
    for t in range(n):
        q[rob.group("wrist")] = unwrapped_wrist_q(T_target[t], prev_wrist)
        conf.update(q)
        wrist_task.set_target(mink.SE3.from_matrix(T_target[t]))
        for k, task in enumerate(tip_tasks):
            task.set_target(mink.SE3.from_translation(tips_hand[t, k]))
        for _ in range(cfg.ik_iterations):
            v = mink.solve_ik(conf, tasks, cfg.dt_s, cfg.solver, damping=cfg.damping,
                              limits=limits)
            conf.integrate_inplace(v, cfg.dt_s)
        q = np.clip(conf.q.copy(), hand.joint_lower, hand.joint_upper)
        if _penetrating(conf, q):  # fall back toward the last collision-free solution
            q = _back_off(conf, q_ref[t - 1] if t > 0 else q_open, q)
            n_backoff += 1
        prev_wrist = q[rob.group("wrist")].copy()
        q_ref[t] = q
        conf.update(q)
        tip_pos[t] = conf.data.site_xpos[tip_ids]
        palm_pos[t] = conf.data.site_xpos[palm_id]

    R_robot = Rotation.from_euler("XYZ", q_ref[:, rob.group("wrist_rot")]).as_matrix()
    return RetargetResult(
        side=side, q_ref=q_ref, robot=rob.name,
        joint_names=rob.joint_names(side, hand.prefix),
        tip_pos_m=tip_pos, tip_target_m=tip_target_world, palm_pos_m=palm_pos,
        tip_err_m=np.linalg.norm(tip_pos - tip_target_world, axis=-1),
        wrist_rot_err_rad=rotation_angle(R_robot, W[:, :3, :3]), scale=scale,
        gaps=gaps, tracked=tracked, collision_backoffs=n_backoff)


__all__ = ["FINGERS", "HandModel", "RetargetError", "RetargetResult", "TIP_LANDMARKS",
           "build_hand_model", "calibrate_scale", "fill_gaps", "human_finger_lengths",
           "retarget_hand", "rotation_angle", "self_collision_pairs"]
