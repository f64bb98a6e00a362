"""Robot models: the XHand (12 DoF) on a floating Cartesian wrist (``engine.robots.xhand``)."""

from engine.robots.xhand import (
    XHAND_COLLISION_GEOM_GROUP,
    XHAND_CONAFFINITY,
    XHAND_CONTYPE,
    XHAND_JOINTS,
    XHandJoint,
    XHandNames,
    actuator_names,
    build_xhand,
    ctrl_from_qpos,
    finger_joint_names,
    tip_site_names,
    wrist_joint_names,
    wrist_pose,
    wrist_qpos,
    xhand_spec,
)

__all__ = [
    "XHAND_COLLISION_GEOM_GROUP", "XHAND_CONAFFINITY", "XHAND_CONTYPE", "XHAND_JOINTS",
    "XHandJoint", "XHandNames", "actuator_names", "build_xhand", "ctrl_from_qpos",
    "finger_joint_names", "tip_site_names", "wrist_joint_names", "wrist_pose", "wrist_qpos",
    "xhand_spec",
]
