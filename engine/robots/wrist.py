"""The floating Cartesian wrist every robot hand rides on (the paper's abstraction of the arm).

The ``<prefix>base`` body carries six joints, in this order: ``wrist_x``, ``wrist_y``,
``wrist_z`` (slides along the world x, y, z axes; their value is the world position of the
wrist, metres) then ``wrist_roll``, ``wrist_pitch``, ``wrist_yaw`` (hinges about x, then the
new y, then the newest z), so that ``R_world_wrist = Rx(roll) · Ry(pitch) · Rz(yaw)``
(intrinsic x-y'-z'', scipy ``Rotation.from_euler("XYZ", [roll, pitch, yaw])``; singular at
pitch = ±π/2). The wrist joint values therefore are the pose ``T_world_wrist`` of the hand
frame, and the ``base`` body frame *is* the hand frame. Each joint has a position actuator
``<joint>_act`` whose ctrl is the absolute target (m or rad).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

WRIST_JOINTS = ("wrist_x", "wrist_y", "wrist_z", "wrist_roll", "wrist_pitch", "wrist_yaw")

WRIST_SLIDE_KP = 1.0e4  # N/m
WRIST_SLIDE_DAMPING = 100.0  # N·s/m
WRIST_SLIDE_FORCE_N = 100.0
WRIST_HINGE_KP = 300.0  # N·m/rad
WRIST_HINGE_DAMPING = 3.0  # N·m·s/rad
WRIST_HINGE_ARMATURE = 0.01  # kg·m² (stands in for the arm; keeps dt ≤ 5 ms stable)
WRIST_HINGE_TORQUE_NM = 10.0


def wrist_joint_names(prefix: str = "right_") -> list[str]:
    """The 6 floating-wrist joint names: x, y, z slides then roll, pitch, yaw hinges."""
    return [prefix + n for n in WRIST_JOINTS]


def wrist_qpos(pos, rotmat) -> np.ndarray:
    """Wrist joint values (x, y, z [m], roll, pitch, yaw [rad]) for ``T_world_wrist``."""
    rpy = Rotation.from_matrix(np.asarray(rotmat, dtype=float)).as_euler("XYZ")
    return np.concatenate([np.asarray(pos, dtype=float), rpy])


def wrist_pose(q6) -> tuple[np.ndarray, np.ndarray]:
    """``(position [m], R_world_wrist)`` from the six wrist joint values."""
    q6 = np.asarray(q6, dtype=float)
    return q6[:3].copy(), Rotation.from_euler("XYZ", q6[3:6]).as_matrix()


def add_wrist_base(spec: mujoco.MjSpec, prefix: str, pos: Sequence[float]) -> mujoco.MjsBody:
    """Add the ``<prefix>base`` body with its six wrist joints at world position ``pos``
    (the slides' reference, so a slide's qpos is the world coordinate of the wrist)."""
    base = spec.worldbody.add_body()
    base.name = prefix + "base"
    base.pos = list(pos)
    for k, name in enumerate(WRIST_JOINTS):
        j = base.add_joint()
        j.name = prefix + name
        axis = np.zeros(3)
        axis[k % 3] = 1.0
        j.axis = axis
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        if k < 3:
            j.type = mujoco.mjtJoint.mjJNT_SLIDE
            j.ref = float(pos[k])  # qpos of a slide = world coordinate of the wrist
            j.damping = [WRIST_SLIDE_DAMPING, 0.0, 0.0]
        else:
            j.type = mujoco.mjtJoint.mjJNT_HINGE
            j.damping = [WRIST_HINGE_DAMPING, 0.0, 0.0]
            j.armature = WRIST_HINGE_ARMATURE
    return base


def position_actuator(spec: mujoco.MjSpec, joint: str, kp: float, force: float,
                      ctrlrange: Sequence[float] | None = None) -> mujoco.MjsActuator:
    """A position actuator ``<joint>_act`` (gain ``kp``, force limit ``force``)."""
    a = spec.add_actuator()
    a.name = joint + "_act"
    a.target = joint
    a.trntype = mujoco.mjtTrn.mjTRN_JOINT
    a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    a.gainprm[0] = kp
    a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    a.biasprm[0] = 0.0
    a.biasprm[1] = -kp
    a.biasprm[2] = 0.0
    a.forcerange = [-force, force]
    a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    if ctrlrange is None:
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    else:
        a.ctrlrange = list(ctrlrange)
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return a


def add_wrist_actuators(spec: mujoco.MjSpec, prefix: str) -> None:
    """The six wrist position actuators (ctrl order = the wrist joints' order)."""
    for k, name in enumerate(WRIST_JOINTS):
        slide = k < 3
        position_actuator(spec, prefix + name, WRIST_SLIDE_KP if slide else WRIST_HINGE_KP,
                          WRIST_SLIDE_FORCE_N if slide else WRIST_HINGE_TORQUE_NM)


def ctrl_from_qpos(model: mujoco.MjModel, qpos) -> np.ndarray:
    """ctrl that holds ``qpos``: each joint actuator's target = its joint's value."""
    ctrl = np.zeros(model.nu)
    for i in range(model.nu):
        if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT:
            ctrl[i] = qpos[model.jnt_qposadr[model.actuator_trnid[i, 0]]]
    return ctrl
