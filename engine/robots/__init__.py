"""Robot hands on a floating Cartesian wrist, behind one interface (``engine.robots.base``).

- :class:`Embodiment` — what the pipeline knows of a hand (joint names and named index
  groups, limits, noise scales, contact geoms, tip sites, the retarget map, ``build``);
- the registry — ``get_robot(name)`` / ``robot_names()`` / ``register``; built in:
  ``xhand`` (our XHand model, ``engine.robots.xhand``, the default) and ``leap`` (MuJoCo
  Menagerie's LEAP hand, ``engine.robots.leap``).
"""

from engine.robots.base import GROUPS, BuiltHand, Embodiment, FingerJoint, RobotError
from engine.robots.registry import get as get_robot
from engine.robots.registry import names as robot_names
from engine.robots.registry import register
from engine.robots.wrist import WRIST_JOINTS, ctrl_from_qpos, wrist_pose, wrist_qpos
from engine.robots.xhand import (
    XHAND,
    XHAND_COLLISION_GEOM_GROUP,
    XHAND_CONAFFINITY,
    XHAND_CONTYPE,
    XHAND_JOINTS,
    XHandJoint,
    XHandNames,
    actuator_names,
    build_xhand,
    finger_joint_names,
    tip_site_names,
    wrist_joint_names,
    xhand_spec,
)

__all__ = [
    "GROUPS", "WRIST_JOINTS", "XHAND", "XHAND_COLLISION_GEOM_GROUP", "XHAND_CONAFFINITY",
    "XHAND_CONTYPE", "XHAND_JOINTS", "BuiltHand", "Embodiment", "FingerJoint", "RobotError",
    "XHandJoint", "XHandNames", "actuator_names", "build_xhand", "ctrl_from_qpos",
    "finger_joint_names", "get_robot", "register", "robot_names", "tip_site_names",
    "wrist_joint_names", "wrist_pose", "wrist_qpos", "xhand_spec",
]
