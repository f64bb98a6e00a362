"""Our own model of the XHand (12-DoF dexterous hand) on a floating wrist, built with MjSpec.

No redistributable model file of the XHand is known, so this one is built from the public
joint list (names, ranges, efforts) and approximate dimensions, from primitives only
(boxes and capsules), so that MJX can simulate it.

Hand frame (same convention as the human hand in ``engine.synth.hand``): origin at the
wrist (centre of the palm's proximal face, mid-thickness), x distal (toward the middle
finger), z dorsal (back of the hand), y = z × x — toward the thumb for the right hand,
toward the little finger for the left hand. Fingers flex toward the palm (−z). At zero
joint angles the hand is flat and the thumb lies in the palm plane, pointing sideways.

Floating wrist: the ``<prefix>base`` body carries six joints, in this order:
``wrist_x``, ``wrist_y``, ``wrist_z`` (slides along the world x, y, z axes; their value
is the world position of the wrist, metres) then ``wrist_roll``, ``wrist_pitch``,
``wrist_yaw`` (hinges about x, then the new y, then the newest z), so that
``R_world_wrist = Rx(roll) · Ry(pitch) · Rz(yaw)`` (intrinsic x-y'-z'', scipy
``Rotation.from_euler("XYZ", [roll, pitch, yaw])``; singular at pitch = ±π/2). The wrist
joint values therefore are the pose ``T_world_wrist`` of the hand frame above; the
``base`` body frame *is* the hand frame. Every joint has a position actuator
``<joint>_act`` whose ctrl is the absolute joint target (m or rad). The hand bodies have
``gravcomp = 1`` (gravity compensation, as the real arm's controller provides).

Left = the right hand mirrored across its x-z plane (y → −y); hinge axes become
``(−ax, ay, −az)`` so that equal joint angles give mirror-image poses and positive
angles still flex toward the palm. All lengths in metres, angles in radians, masses in kg.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from .base import BuiltHand, Embodiment, FingerJoint
from .wrist import (WRIST_HINGE_ARMATURE, WRIST_HINGE_DAMPING, WRIST_HINGE_KP,  # noqa: F401
                    WRIST_HINGE_TORQUE_NM, WRIST_JOINTS, WRIST_SLIDE_DAMPING, WRIST_SLIDE_FORCE_N,
                    WRIST_SLIDE_KP, add_wrist_actuators, add_wrist_base, ctrl_from_qpos,
                    position_actuator, wrist_joint_names, wrist_pose, wrist_qpos)

# ----------------------------------------------------------------------------- joints


#: One finger joint of the XHand: name (without prefix), range (rad), effort (N·m).
XHandJoint = FingerJoint


_PROXIMAL_EFFORT_NM = 1.1
_DISTAL_EFFORT_NM = 0.4

# Public joint list, in the model's qpos / ctrl order (after the six wrist joints).
XHAND_JOINTS: tuple[XHandJoint, ...] = (
    XHandJoint("thumb_bend", 0.0, 1.83, _PROXIMAL_EFFORT_NM, "thumb"),
    XHandJoint("thumb_rota1", -1.05, 1.57, _PROXIMAL_EFFORT_NM, "thumb"),
    XHandJoint("thumb_rota2", -0.175, 1.83, _DISTAL_EFFORT_NM, "thumb"),
    XHandJoint("index_bend", -0.175, 0.175, _PROXIMAL_EFFORT_NM, "index"),
    XHandJoint("index_joint1", 0.0, 1.92, _PROXIMAL_EFFORT_NM, "index"),
    XHandJoint("index_joint2", 0.0, 1.92, _DISTAL_EFFORT_NM, "index"),
    XHandJoint("mid_joint1", 0.0, 1.92, _PROXIMAL_EFFORT_NM, "middle"),
    XHandJoint("mid_joint2", 0.0, 1.94, _DISTAL_EFFORT_NM, "middle"),
    XHandJoint("ring_joint1", 0.0, 1.92, _PROXIMAL_EFFORT_NM, "ring"),
    XHandJoint("ring_joint2", 0.0, 1.92, _DISTAL_EFFORT_NM, "ring"),
    XHandJoint("pinky_joint1", 0.0, 1.92, _PROXIMAL_EFFORT_NM, "pinky"),
    XHandJoint("pinky_joint2", 0.0, 1.92, _DISTAL_EFFORT_NM, "pinky"),
)
_JOINT = {j.name: j for j in XHAND_JOINTS}
FINGERS = ("thumb", "index", "middle", "ring", "pinky")

# Named finger poses (rad, XHAND_JOINTS order).
REST_POSE = np.zeros(12)  # flat hand, thumb sideways in the palm plane
OPEN_POSE = np.array([1.0, 0.25, 0.1, 0.0, 0, 0, 0, 0, 0, 0, 0, 0])  # pre-grasp: thumb opposed
HALF_CLOSED_POSE = np.array([1.25, 0.35, 0.4, 0.0, 0.9, 0.8, 0.95, 0.85, 1.0, 0.9, 1.05, 0.95])

# ------------------------------------------------------------------ gains and physics
FINGER_KP = {"proximal": 3.0, "distal": 1.2}  # N·m/rad; effort saturates at ~0.35 rad error
FINGER_DAMPING = {"proximal": 0.10, "distal": 0.05}  # N·m·s/rad (joint damping)
FINGER_ARMATURE = {"proximal": 0.002, "distal": 0.001}  # kg·m² (reflected gear inertia)

# ------------------------------------------------------------------- collision setup
# Bit layout shared with engine.synth (objects/table: contype 1, conaffinity 3; human hand:
# contype 2, conaffinity 0). The XHand uses bit 4: it collides with objects, the table and
# the floor (their contype 1 & our conaffinity), with itself (fingers against fingers and
# palm) and with the other hand, never with the human hand.
XHAND_CONTYPE = 4
XHAND_CONAFFINITY = 1 | 4
XHAND_COLLISION_GEOM_GROUP = 2  # rendered by default (groups 0-2), unlike menagerie's 3
XHAND_VISUAL_GEOM_GROUP = 1  # decoration only (contype = conaffinity = 0, massless)
SITE_GROUP = 4

# ------------------------------------------------------------------- dimensions (right)
PALM_HALF_SIZE = (0.050, 0.045, 0.015)  # box half-extents along x, y, z
PALM_CENTER = (0.050, 0.0, 0.0)
PALM_MASS_KG = 0.75  # motors live in the palm; whole hand ≈ 1.1 kg like the real one
PHALANX_DENSITY = 1500.0  # kg/m³
PALM_SITE = (0.050, 0.0, -0.015)  # palm centre on the palmar surface

# MCP joint position, fan angle about z (rad), (proximal, distal) lengths and radii.
FINGER_GEOMETRY = {
    "index": dict(mcp=(0.100, 0.0340, 0.0), fan=0.15, lengths=(0.046, 0.052),
                  radii=(0.0105, 0.0095)),
    "middle": dict(mcp=(0.102, 0.0115, 0.0), fan=0.0, lengths=(0.048, 0.054),
                   radii=(0.0105, 0.0095)),
    "ring": dict(mcp=(0.100, -0.0115, 0.0), fan=0.0, lengths=(0.046, 0.052),
                 radii=(0.0105, 0.0095)),
    "pinky": dict(mcp=(0.096, -0.0340, 0.0), fan=0.0, lengths=(0.040, 0.048),
                  radii=(0.0100, 0.0090)),
}
# Thumb: bend axis position, rest direction of the metacarpal (in the palm plane),
# (metacarpal, proximal, distal) lengths and radii.
THUMB_GEOMETRY = dict(base=(0.028, 0.028, -0.008), direction=(0.45, 1.0, 0.0),
                      lengths=(0.036, 0.046, 0.040), radii=(0.0120, 0.0110, 0.0100))

PALM_RGBA = [0.22, 0.22, 0.25, 1.0]
LINK_RGBA = [0.78, 0.78, 0.80, 1.0]
TIP_RGBA = [0.30, 0.30, 0.33, 1.0]
FRICTION = [1.0, 0.02, 0.0005]  # sliding, torsional, rolling


def finger_joint_names(prefix: str = "right_") -> list[str]:
    """The 12 finger joint names (XHAND_JOINTS order) with ``prefix``."""
    return [prefix + j.name for j in XHAND_JOINTS]


def actuator_names(prefix: str = "right_") -> list[str]:
    """The 18 actuator names of one hand in ctrl order: 6 wrist, then 12 finger."""
    return [n + "_act" for n in wrist_joint_names(prefix) + finger_joint_names(prefix)]


def tip_site_names(prefix: str = "right_") -> list[str]:
    """Fingertip site names, thumb to pinky."""
    return [prefix + f + "_tip" for f in FINGERS]


@dataclass(frozen=True)
class XHandNames:
    """Names of one built hand (all prefixed)."""

    side: str
    prefix: str
    base: str
    wrist_joints: list[str]
    finger_joints: list[str]
    actuators: list[str]
    palm_site: str
    tip_sites: list[str]
    collision_geoms: list[str] = field(default_factory=list)


# ------------------------------------------------------------------- wrist pose helpers


# ------------------------------------------------------------------------ building


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


class _Mirror:
    """Maps right-hand geometry to ``side``: points y → −y, hinge axes (−x, y, −z)."""

    def __init__(self, side: str):
        self.left = side == "left"

    def p(self, v) -> np.ndarray:
        v = np.array(v, dtype=float)
        if self.left:
            v[1] = -v[1]
        return v

    def axis(self, a) -> np.ndarray:
        a = np.array(a, dtype=float)
        if self.left:
            a[0], a[2] = -a[0], -a[2]
        return a


def _collision_geom(body, name: str, rgba, condim: int = 3):
    g = body.add_geom()
    g.name = name
    g.rgba = rgba
    g.friction = FRICTION
    g.condim = condim
    g.contype, g.conaffinity = XHAND_CONTYPE, XHAND_CONAFFINITY
    g.group = XHAND_COLLISION_GEOM_GROUP
    return g


def _capsule(body, name, start, end, radius, rgba, condim=3):
    g = _collision_geom(body, name, rgba, condim)
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = np.concatenate([start, end])
    g.size = [radius, 0, 0]
    g.density = PHALANX_DENSITY
    return g


def _site(body, name, pos):
    s = body.add_site()
    s.name = name
    s.pos = pos
    s.size = [0.004, 0, 0]
    s.rgba = [1.0, 0.2, 0.2, 0.0]
    s.group = SITE_GROUP
    return s


def _finger_joint(body, prefix: str, name: str, axis, kind: str):
    j = body.add_joint()
    j.name = prefix + name
    j.type = mujoco.mjtJoint.mjJNT_HINGE
    j.axis = axis
    j.range = [_JOINT[name].lower, _JOINT[name].upper]
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.damping = [FINGER_DAMPING[kind], 0.0, 0.0]
    j.armature = FINGER_ARMATURE[kind]
    return j


def build_xhand(spec: mujoco.MjSpec, side: str = "right", prefix: str | None = None,
                pos=(0.0, 0.0, 0.3), gravcomp: bool = True) -> XHandNames:
    """Add one XHand on a floating wrist to ``spec``; returns its (prefixed) names.

    ``prefix`` defaults to ``"<side>_"``. ``pos`` (world, m) is the initial wrist
    position (the slide joints' reference, so ``qpos`` of the slides is the world
    position); the initial orientation is identity (palm down, fingers along world +x).
    ``gravcomp`` sets ``body.gravcomp = 1`` on every hand body.
    """
    if side not in ("left", "right"):
        raise ValueError(f"XHand side must be 'left' or 'right', got {side!r}")
    spec.compiler.degree = False  # every angle in this project is in radians
    p = f"{side}_" if prefix is None else prefix
    m = _Mirror(side)
    bodies = []
    collision: list[str] = []

    # ---- floating wrist: slides along world axes, then roll / pitch / yaw hinges
    base = add_wrist_base(spec, p, pos)
    bodies.append(base)

    # ---- palm (box) and a visual wrist flange
    palm = _collision_geom(base, p + "palm", PALM_RGBA)
    palm.type = mujoco.mjtGeom.mjGEOM_BOX
    palm.pos = m.p(PALM_CENTER)
    palm.size = list(PALM_HALF_SIZE)
    palm.mass = PALM_MASS_KG
    collision.append(palm.name)
    flange = base.add_geom()
    flange.name = p + "flange"
    flange.type = mujoco.mjtGeom.mjGEOM_BOX
    flange.pos = [-0.008, 0.0, 0.0]
    flange.size = [0.008, 0.032, 0.020]
    flange.rgba = [0.45, 0.45, 0.48, 1.0]
    flange.contype = flange.conaffinity = 0
    flange.group = XHAND_VISUAL_GEOM_GROUP
    flange.density = 0.0
    _site(base, p + "palm", m.p(PALM_SITE))

    # ---- thumb: bend swings the metacarpal about the palm's long axis (toward −z),
    # rota1 / rota2 curl the phalanges (in the palm plane at bend = 0, toward the
    # fingertips when the thumb is opposed).
    tg = THUMB_GEOMETRY
    d = _unit(m.p(tg["direction"]))
    L, R = tg["lengths"], tg["radii"]
    body = base.add_body()
    body.name = p + "thumb_metacarpal"
    body.pos = m.p(tg["base"])
    bodies.append(body)
    _finger_joint(body, p, "thumb_bend", m.axis((-1.0, 0.0, 0.0)), "proximal")
    collision.append(_capsule(body, p + "thumb_metacarpal", (0, 0, 0), d * L[0], R[0],
                              LINK_RGBA).name)
    curl_axis = m.axis((0.0, 0.0, -1.0))
    for k, (seg, jname, kind) in enumerate((("proximal", "thumb_rota1", "proximal"),
                                            ("distal", "thumb_rota2", "distal"))):
        child = body.add_body()
        child.name = p + "thumb_" + seg
        child.pos = d * L[k]
        bodies.append(child)
        _finger_joint(child, p, jname, curl_axis, kind)
        length, radius = L[k + 1], R[k + 1]
        end = d * (length if seg == "proximal" else length - radius)
        collision.append(_capsule(child, p + "thumb_" + seg, (0, 0, 0), end, radius,
                                  LINK_RGBA if seg == "proximal" else TIP_RGBA,
                                  condim=3 if seg == "proximal" else 4).name)
        body = child
    _site(body, p + "thumb_tip", d * (L[2] - R[2]))

    # ---- index (abduction + 2 flexion), middle / ring / pinky (2 flexion each)
    joint_prefix = {"index": "index", "middle": "mid", "ring": "ring", "pinky": "pinky"}
    for finger, geo in FINGER_GEOMETRY.items():
        fan = geo["fan"]
        dirf = _unit(m.p((np.cos(fan), np.sin(fan), 0.0)))
        # positive flexion turns the finger direction toward −z (palmar)
        flex = m.axis((-np.sin(fan), np.cos(fan), 0.0))
        L, R = geo["lengths"], geo["radii"]
        jp = joint_prefix[finger]
        prox = base.add_body()
        prox.name = p + finger + "_proximal"
        prox.pos = m.p(geo["mcp"])
        bodies.append(prox)
        if finger == "index":
            _finger_joint(prox, p, "index_bend", m.axis((0.0, 0.0, 1.0)), "proximal")
        _finger_joint(prox, p, jp + "_joint1", flex, "proximal")
        collision.append(_capsule(prox, p + finger + "_proximal", (0, 0, 0), dirf * L[0],
                                  R[0], LINK_RGBA).name)
        dist = prox.add_body()
        dist.name = p + finger + "_distal"
        dist.pos = dirf * L[0]
        bodies.append(dist)
        _finger_joint(dist, p, jp + "_joint2", flex, "distal")
        collision.append(_capsule(dist, p + finger + "_distal", (0, 0, 0),
                                  dirf * (L[1] - R[1]), R[1], TIP_RGBA, condim=4).name)
        _site(dist, p + finger + "_tip", dirf * (L[1] - R[1]))

    if gravcomp:
        for b in bodies:
            b.gravcomp = 1.0

    # ---- actuators: wrist first, then fingers (ctrl order = qpos order)
    add_wrist_actuators(spec, p)
    for j in XHAND_JOINTS:
        kind = "proximal" if j.effort == _PROXIMAL_EFFORT_NM else "distal"
        position_actuator(spec, p + j.name, FINGER_KP[kind], j.effort, (j.lower, j.upper))

    return XHandNames(side=side, prefix=p, base=p + "base",
                      wrist_joints=wrist_joint_names(p), finger_joints=finger_joint_names(p),
                      actuators=actuator_names(p), palm_site=p + "palm",
                      tip_sites=tip_site_names(p), collision_geoms=collision)


# ------------------------------------------------------------------ standalone specs
BIMANUAL_SEPARATION_M = 0.4
_HAND_HEIGHT_M = 0.3


def xhand_spec(variant: str = "right", gravcomp: bool = True) -> mujoco.MjSpec:
    """A standalone scene: floor, light, camera ``overview`` and the hand(s).

    ``variant``: ``"right"``, ``"left"`` (one hand, prefix ``"<side>_"``, wrist at
    (0, 0, 0.3)) or ``"bimanual"`` (``left_`` at y = +0.2, ``right_`` at y = −0.2, both
    palm down with fingers along +x, i.e. a robot facing +x). Keyframe ``home`` holds the
    initial pose (qpos0 and the matching ctrl). Timestep 2 ms, implicitfast integrator.
    """
    if variant not in ("right", "left", "bimanual"):
        raise ValueError(f"XHand variant must be right, left or bimanual, got {variant!r}")
    spec = mujoco.MjSpec()
    spec.modelname = f"xhand_{variant}"
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    spec.visual.map.znear = 0.01
    spec.stat.extent = 0.6
    spec.stat.center = [0.1, 0.0, _HAND_HEIGHT_M]

    sky = spec.add_texture()
    sky.name = "sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1 = [0.95, 0.96, 0.98]
    sky.rgb2 = [0.70, 0.74, 0.80]
    sky.width = 64
    sky.height = 64
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [2.0, 2.0, 0.1]
    floor.rgba = [0.82, 0.82, 0.80, 1.0]
    light = spec.worldbody.add_light()
    light.name = "sun"
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.pos = [0.0, 0.0, 2.0]
    light.dir = [-0.3, 0.2, -1.0]
    light.diffuse = [0.7, 0.7, 0.7]
    light.castshadow = False

    if variant == "bimanual":
        half = BIMANUAL_SEPARATION_M / 2
        build_xhand(spec, "left", "left_", pos=(0.0, half, _HAND_HEIGHT_M), gravcomp=gravcomp)
        build_xhand(spec, "right", "right_", pos=(0.0, -half, _HAND_HEIGHT_M),
                    gravcomp=gravcomp)
    else:
        build_xhand(spec, variant, pos=(0.0, 0.0, _HAND_HEIGHT_M), gravcomp=gravcomp)

    cam = spec.worldbody.add_camera()
    cam.name = "overview"
    eye = np.array([0.75, 0.45, 0.62]) if variant == "bimanual" else np.array([0.45, 0.30, 0.5])
    look_at_camera(cam, eye, np.array([0.08, 0.0, _HAND_HEIGHT_M + 0.04]))
    cam.fovy = 45.0  # degrees (MuJoCo's unit for fovy)

    model = spec.compile()
    key = spec.add_key()
    key.name = "home"
    key.qpos = model.qpos0.copy()
    key.ctrl = ctrl_from_qpos(model, model.qpos0)
    return spec


def look_at_camera(cam, eye, target, up=(0.0, 0.0, 1.0)) -> None:
    """Place an MjSpec camera at ``eye`` (world, m) looking at ``target``."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    back = _unit(eye - target)  # MuJoCo cameras look along their −z
    right = _unit(np.cross(np.asarray(up, float), back))
    upv = np.cross(back, right)
    cam.pos = eye
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, upv, back]).ravel())
    cam.quat = quat


# ------------------------------------------------------------------ the embodiment


def _build(spec: mujoco.MjSpec, side: str, prefix: str, pos: tuple[float, float, float],
           gravcomp: bool) -> BuiltHand:
    n = build_xhand(spec, side, prefix, pos=pos, gravcomp=gravcomp)
    return BuiltHand(side=side, prefix=prefix, base=n.base,
                     joints=n.wrist_joints + n.finger_joints, actuators=n.actuators,
                     palm_site=n.palm_site, tip_sites=n.tip_sites,
                     collision_geoms=n.collision_geoms)


def _self_collision() -> tuple[tuple[tuple[str, ...], tuple[str, ...]], ...]:
    """Finger geom pairs the retargeting IK keeps apart: the thumb vs the other fingers'
    links, neighbouring distal links, distal links vs the palm."""
    thumb = ("thumb_proximal", "thumb_distal")
    others = tuple(f"{f}_{s}" for f in FINGERS[1:] for s in ("proximal", "distal"))
    distal = tuple(f"{f}_distal" for f in FINGERS[1:])
    pairs = [(thumb, others)]
    pairs += [((a,), (b,)) for a, b in zip(distal[:-1], distal[1:])]
    pairs.append((distal + ("thumb_distal",), ("palm",)))
    return tuple(pairs)


#: The XHand as the pipeline sees it (``robot.name: xhand``).
XHAND = Embodiment(
    name="xhand", robot_type="xhand_floating_wrist", finger_joints=XHAND_JOINTS,
    fingers=FINGERS, tip_landmarks=(4, 8, 12, 16, 20),
    scale_fingers=FINGERS[1:],
    scale_chains=((0, 5, 6, 7, 8), (0, 9, 10, 11, 12), (0, 13, 14, 15, 16),
                  (0, 17, 18, 19, 20)),
    thumb_geoms=("thumb_proximal", "thumb_distal"),
    other_geoms=tuple(f"{f}_{s}" for f in FINGERS[1:] for s in ("proximal", "distal")),
    self_collision=_self_collision(), open_pose=tuple(float(v) for v in OPEN_POSE),
    builder=_build,
    description="our XHand model (12 DoF, capsules and boxes) on the floating wrist")
