"""A MANO-like human hand and forearm for the synthetic world, built with MjSpec.

Hand frame (same as ``hands.npz`` ``wrist_pose``): origin at the wrist joint centre,
x distal (toward the middle-finger MCP), z dorsal (back of the hand), y = z × x —
toward the thumb for the right hand, toward the little finger for the left hand.
Fingers flex toward the palm (−z).

Kinematics (20 DoF, about MANO's articulation without its twist DoFs):
- thumb: CMC palmar abduction + CMC opposition, MCP flexion, IP flexion (4)
- index/middle/ring/little: MCP abduction + MCP flexion, PIP flexion, DIP flexion (4 each)

The 21 landmarks (MediaPipe order, see ``engine.episode.landmarks``) are sites named
``lm_00`` … ``lm_20``; the root body is driven along a planned path by a weld to a
mocap body (``<prefix>target``). Forearm and upper arm are kinematic (mocap, no
collision) bodies placed by a two-bone arm IK each control step.
All lengths in metres, angles in radians. Dimensions are for a hand of length
(wrist crease → middle fingertip) 0.19 m and scale linearly with ``hand_length_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

REFERENCE_HAND_LENGTH_M = 0.19

FINGERS = ("index", "middle", "ring", "pinky")
# MCP position in the hand frame (right hand), fan angle about z, phalanx lengths, radii.
_FINGER_GEOMETRY = {
    "index": dict(mcp=(0.092, 0.026, 0.0), fan=0.10, lengths=(0.046, 0.026, 0.022),
                  radii=(0.0098, 0.0088, 0.0078)),
    "middle": dict(mcp=(0.096, 0.006, 0.0), fan=0.0, lengths=(0.050, 0.030, 0.024),
                   radii=(0.0102, 0.0092, 0.0080)),
    "ring": dict(mcp=(0.091, -0.013, 0.0), fan=-0.08, lengths=(0.046, 0.028, 0.023),
                 radii=(0.0096, 0.0086, 0.0076)),
    "pinky": dict(mcp=(0.082, -0.030, 0.0), fan=-0.18, lengths=(0.037, 0.021, 0.020),
                  radii=(0.0088, 0.0078, 0.0068)),
}
_THUMB = dict(cmc=(0.024, 0.026, -0.010), direction=(0.66, 0.72, -0.20),
              lengths=(0.044, 0.032, 0.027), radii=(0.0135, 0.0115, 0.0100))

# Joint ranges (rad): finger MCP abduction, MCP flexion, PIP, DIP; thumb joints.
_FINGER_RANGES = {"abd": (-0.30, 0.30), "mcp": (-0.35, 1.60), "pip": (0.0, 1.85),
                  "dip": (0.0, 1.40)}
_THUMB_RANGES = {"cmc_abd": (-0.40, 1.00), "cmc_opp": (-0.50, 1.20),
                 "mcp": (-0.20, 1.10), "ip": (-0.30, 1.40)}

FOREARM_LENGTH_M = 0.26  # wrist -> elbow, for the reference hand
UPPERARM_LENGTH_M = 0.30  # elbow -> shoulder
# Collision bits: the hand collides with objects and the table but not with itself
# (MuJoCo collides a pair if contype_a & conaffinity_b or contype_b & conaffinity_a).
HAND_CONTYPE, HAND_CONAFFINITY = 2, 0
OBJECT_CONTYPE, OBJECT_CONAFFINITY = 1, 3
SKIN_RGBA_RANGE = ((0.55, 0.36, 0.27), (0.93, 0.76, 0.64))  # dark to light skin tones


@dataclass(frozen=True)
class HandParams:
    """Per-episode hand parameters."""

    side: str = "right"
    hand_length_m: float = REFERENCE_HAND_LENGTH_M
    skin_rgb: tuple[float, float, float] = (0.86, 0.66, 0.54)
    sleeve_rgb: tuple[float, float, float] = (0.20, 0.28, 0.45)
    friction: float = 1.3

    @property
    def scale(self) -> float:
        return self.hand_length_m / REFERENCE_HAND_LENGTH_M


def joint_names(side: str) -> list[str]:
    """The 20 hand joint names in the order of ``gt/joint_angles.npz``."""
    p = f"{side}_"
    names = [p + "thumb_cmc_abd", p + "thumb_cmc_opp", p + "thumb_mcp", p + "thumb_ip"]
    for f in FINGERS:
        names += [p + f"{f}_abd", p + f"{f}_mcp", p + f"{f}_pip", p + f"{f}_dip"]
    return names


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _mirror(v, side: str) -> np.ndarray:
    """Mirror a right-hand vector across the hand's x-z plane for the left hand."""
    v = np.array(v, dtype=float)
    if side == "left":
        v[1] = -v[1]
    return v


def _capsule(body, start, end, radius, rgba, name, params: HandParams, collide=True):
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = np.concatenate([start, end])
    g.size = [radius, 0, 0]
    g.rgba = rgba
    g.friction = [params.friction, 0.02, 0.0005]
    g.condim = 4
    g.density = 1100.0
    g.contype, g.conaffinity = HAND_CONTYPE, HAND_CONAFFINITY
    if not collide:
        g.contype = 0
        g.conaffinity = 0
    return g


def _site(body, pos, name):
    s = body.add_site()
    s.name = name
    s.pos = pos
    s.size = [0.003, 0, 0]
    s.rgba = [1, 0, 0, 0]
    s.group = 4
    return s


def add_human_hand(spec: mujoco.MjSpec, params: HandParams, prefix: str | None = None,
                   init_pos=(0.3, -0.1, 0.9)) -> dict:
    """Add hand + forearm + upper arm to ``spec``. Returns name lookups.

    Bodies and geoms are prefixed ``<side>_``; the mocap target is ``<side>_target``.
    """
    spec.compiler.degree = False  # every angle in this project is in radians
    side = params.side
    if side not in ("left", "right"):
        raise ValueError(f"hand side must be 'left' or 'right', got {side!r}")
    p = prefix or f"{side}_"
    s = params.scale
    skin = list(params.skin_rgb) + [1.0]
    sleeve = list(params.sleeve_rgb) + [1.0]
    sign = 1.0 if side == "right" else -1.0

    target = spec.worldbody.add_body()
    target.name = p + "target"
    target.mocap = True
    target.pos = init_pos

    root = spec.worldbody.add_body()
    root.name = p + "hand"
    root.pos = init_pos
    fj = root.add_freejoint()
    fj.name = p + "root"
    # Palm: flattened ellipsoid + a capsule across the knuckles + a heel capsule.
    palm = root.add_geom()
    palm.name = p + "palm"
    palm.type = mujoco.mjtGeom.mjGEOM_ELLIPSOID
    palm.pos = _mirror((0.048 * s, -0.002 * s, 0.0), side)
    palm.size = [0.050 * s, 0.042 * s, 0.0155 * s]
    palm.rgba = skin
    palm.friction = [params.friction, 0.02, 0.0005]
    palm.condim = 4
    palm.density = 1100.0
    palm.contype, palm.conaffinity = HAND_CONTYPE, HAND_CONAFFINITY
    _capsule(root, _mirror((0.084 * s, 0.024 * s, 0), side), _mirror((0.078 * s, -0.028 * s, 0), side),
             0.0125 * s, skin, p + "knuckles", params)
    _capsule(root, _mirror((0.012 * s, 0.018 * s, -0.002 * s), side),
             _mirror((0.012 * s, -0.020 * s, -0.002 * s), side), 0.0150 * s, skin, p + "heel", params)
    _capsule(root, _mirror((0.022 * s, 0.020 * s, -0.008 * s), side),
             _mirror((0.048 * s, 0.026 * s, -0.010 * s), side), 0.0120 * s, skin, p + "thenar", params)
    # distal forearm just behind the wrist: blocks objects squeezed toward the wrist
    _capsule(root, (0.004 * s, 0, -0.002 * s), (-0.05 * s, 0, -0.002 * s), 0.021 * s, skin,
             p + "wrist", params)
    _site(root, (0, 0, 0), p + "lm_00")
    _site(root, _mirror((0.055 * s, 0.0, -0.017 * s), side), p + "palm_center")

    names = joint_names(side)
    jn = iter(names)
    lm = 1
    # Thumb chain: all body frames keep the hand-frame orientation; joint axes carry the
    # anatomy. CMC opposition rotates about the palm normal, palmar abduction about the
    # axis perpendicular to the thumb in the palm plane, MCP/IP curl toward the palm centre.
    d = _unit(_mirror(_THUMB["direction"], side))
    z = np.array([0, 0, 1.0])
    curl = _unit(np.array([0.25, -0.6 * sign, -1.0]))
    curl = _unit(curl - curl.dot(d) * d)
    ax_curl = _unit(np.cross(d, curl))
    ax_abd = _unit(np.cross(d, z)) * (-1.0)
    ax_opp = -z * sign
    cmc = np.array(_mirror(_THUMB["cmc"], side)) * s
    body = root.add_body()
    body.name = p + "thumb_meta"
    body.pos = cmc
    _site(body, (0, 0, 0), p + f"lm_{lm:02d}")
    lm += 1
    for axis, key in ((ax_abd, "cmc_abd"), (ax_opp, "cmc_opp")):
        j = body.add_joint()
        j.name = next(jn)
        j.axis = axis
        j.range = _THUMB_RANGES[key]
    seg_keys = ("mcp", "ip")
    L = np.array(_THUMB["lengths"]) * s
    R = np.array(_THUMB["radii"]) * s
    for k in range(3):
        _capsule(body, (0, 0, 0), d * L[k] * (0.99 if k < 2 else 0.72), R[k], skin,
                 p + f"thumb_geom{k}", params)
        if k < 2:
            child = body.add_body()
            child.name = p + f"thumb_{seg_keys[k]}_body"
            child.pos = d * L[k]
            _site(child, (0, 0, 0), p + f"lm_{lm:02d}")
            lm += 1
            j = child.add_joint()
            j.name = next(jn)
            j.axis = ax_curl
            j.range = _THUMB_RANGES[seg_keys[k]]
            body = child
    _site(body, d * L[2] * 0.85, p + f"lm_{lm:02d}")
    lm += 1

    for f in FINGERS:
        geo = _FINGER_GEOMETRY[f]
        fan = geo["fan"] * sign
        dirf = np.array([np.cos(fan), np.sin(fan), 0.0])
        ax_flex = _unit(np.cross(dirf, -z)) * (-1.0)  # positive angle curls toward −z
        # check orientation: R(ax, +θ) dirf should move toward −z
        if np.cross(ax_flex, dirf)[2] > 0:
            ax_flex = -ax_flex
        body = root.add_body()
        body.name = p + f"{f}_prox"
        body.pos = np.array(_mirror(geo["mcp"], side)) * s
        _site(body, (0, 0, 0), p + f"lm_{lm:02d}")
        lm += 1
        j = body.add_joint()
        j.name = next(jn)
        j.axis = z
        j.range = _FINGER_RANGES["abd"]
        j = body.add_joint()
        j.name = next(jn)
        j.axis = ax_flex
        j.range = _FINGER_RANGES["mcp"]
        L = np.array(geo["lengths"]) * s
        R = np.array(geo["radii"]) * s
        for k in range(3):
            _capsule(body, (0, 0, 0), dirf * L[k] * (0.99 if k < 2 else 0.70), R[k], skin,
                     p + f"{f}_geom{k}", params)
            if k < 2:
                child = body.add_body()
                child.name = p + f"{f}_{('mid', 'dist')[k]}"
                child.pos = dirf * L[k]
                _site(child, (0, 0, 0), p + f"lm_{lm:02d}")
                lm += 1
                j = child.add_joint()
                j.name = next(jn)
                j.axis = ax_flex
                j.range = _FINGER_RANGES[("pip", "dip")[k]]
                body = child
        _site(body, dirf * L[2] * 0.85, p + f"lm_{lm:02d}")
        lm += 1
    assert lm == 21

    # Kinematic arm (visual only): forearm and upper arm capsules placed by arm IK.
    for part, radius, half in (("forearm", 0.030, FOREARM_LENGTH_M / 2),
                               ("upperarm", 0.042, UPPERARM_LENGTH_M / 2)):
        b = spec.worldbody.add_body()
        b.name = p + part
        b.mocap = True
        g = b.add_geom()
        g.name = p + part + "_geom"
        g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        g.size = [radius * s, half * s, 0]  # capsule along the body's z axis
        g.rgba = skin if part == "forearm" else sleeve
        g.contype = 0
        g.conaffinity = 0
        g.density = 0.0

    # Finger position actuators (torque-limited, so fingers stop at contact).
    for name in names:
        a = spec.add_actuator()
        a.name = name + "_act"
        a.target = name
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        kp = 3.0
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[0] = kp
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[0] = 0.0
        a.biasprm[1] = -kp
        a.biasprm[2] = -0.06
        lim = 1.0 if ("mcp" in name or "cmc" in name or "abd" in name) else 0.6
        a.forcerange = [-lim, lim]
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.ctrlrange = [-2.0, 2.0]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    for j in spec.joints:
        if j.name in names:
            j.damping = [0.02, 0.0, 0.0]
            j.armature = 0.0005

    w = spec.add_equality()
    w.type = mujoco.mjtEq.mjEQ_WELD
    w.objtype = mujoco.mjtObj.mjOBJ_BODY
    w.name1 = p + "hand"
    w.name2 = p + "target"
    data = np.zeros(11)
    data[6] = 1.0  # relpose quat (w) = identity: the hand frame coincides with the target
    data[10] = 1.0  # torquescale
    w.data = np.concatenate([data, np.zeros(len(w.data) - 11)])
    w.solref = [0.01, 1.0]
    w.name = p + "wrist_weld"
    return {"root": p + "hand", "target": p + "target", "joints": names,
            "forearm": p + "forearm", "upperarm": p + "upperarm",
            "landmark_sites": [p + f"lm_{i:02d}" for i in range(21)], "prefix": p}
