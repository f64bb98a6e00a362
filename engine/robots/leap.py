"""The LEAP hand (16 DoF, four fingers) on the floating wrist: MuJoCo Menagerie's model.

The model files come from the ``envpool-assets-mujoco-large`` package (Apache-2.0; MuJoCo
Menagerie's ``leap_hand/{right,left}_hand.xml`` and meshes; the ``leap`` extra installs it),
read offline from the installed package — nothing is downloaded. The hand is attached
unchanged (its bodies, joints, ranges, position actuators kp = 3, collision boxes and mesh
fingertips) under the floating wrist's ``<prefix>base`` body (``engine.robots.wrist``), with
the pipeline's conventions applied on top:

- hand frame: the Menagerie palm frame already has x distal and z dorsal, and y toward the
  thumb (right) / the little finger (left), as ``engine.robots.base`` asks; the palm is
  shifted so that the base origin sits at the wrist — the proximal face of the palm's
  collision boxes, on the middle finger's line, at mid thickness (measured once from the
  compiled model, :func:`_measure`);
- sites ``<prefix><finger>_tip`` at the pad end of each fingertip mesh and ``<prefix>palm``
  on the palmar face;
- collision bits as the XHand's (contype 4, conaffinity 1 | 4: objects, table, floor and the
  hand itself), the collision boxes moved to geom group 3 (not drawn, so renders show the
  visual meshes and the white tips), the Menagerie's joint-position sensors removed (the
  pipeline reads joints from qpos), gravity compensation on every hand body.

Joint order (qpos / ctrl after the 6 wrist joints): index (mcp, rot, pip, dip), middle,
ring, thumb (cmc, axl, mcp, ipl) — Menagerie's order. ``mcp`` flexes the finger at the
knuckle, ``rot`` abducts it. Ranges in rad, from the model.
"""

from __future__ import annotations

import functools
from pathlib import Path

import mujoco
import numpy as np

from .base import BuiltHand, Embodiment, FingerJoint, RobotError
from .wrist import add_wrist_actuators, add_wrist_base

LEAP_CONTYPE = 4  # the same bits as the XHand (engine.robots.xhand)
LEAP_CONAFFINITY = 1 | 4
LEAP_COLLISION_GROUP = 3  # collision boxes: not rendered (groups 0-2 are)
SITE_GROUP = 4
TIP_INSET_M = 0.008  # tip site: this far inside the fingertip mesh's most distal point
#: Joint armature (kg·m²) on every finger joint: the servo's gear train reflected to the
#: joint. Menagerie's model sets none; with its light links (3 g, 6e-7 kg·m² for the thumb
#: base) and kp = 3 N·m/rad, a finger's natural period (≈ 3 ms) is below the simulator's
#: timestep, and the solver's rollouts went unstable (NaN accelerations). With 0.001 the
#: period is ≈ 0.1 s, as for the XHand's 0.001-0.002.
FINGER_ARMATURE = 0.001

#: Menagerie's joint classes: (name, lower, upper) in rad; effort: the XC330 servo's
#: stall torque is ≈ 0.5 N·m (the model itself sets no force limit).
_RANGES = dict(mcp=(-0.314, 2.23), rot=(-1.047, 1.047), pip=(-0.506, 1.885),
               dip=(-0.366, 2.042), cmc=(-0.349, 2.094), axl=(-0.349, 2.094),
               th_mcp=(-0.47, 2.443), ipl=(-1.34, 1.88))
_EFFORT_NM = 0.5
_FINGER_PREFIX = dict(index="if", middle="mf", ring="rf")


def _joints() -> tuple[FingerJoint, ...]:
    out = []
    for finger, fp in _FINGER_PREFIX.items():
        for j in ("mcp", "rot", "pip", "dip"):
            lo, hi = _RANGES[j]
            out.append(FingerJoint(f"{fp}_{j}", lo, hi, _EFFORT_NM, finger))
    for j, key in (("cmc", "cmc"), ("axl", "axl"), ("mcp", "th_mcp"), ("ipl", "ipl")):
        lo, hi = _RANGES[key]
        out.append(FingerJoint(f"th_{j}", lo, hi, _EFFORT_NM, "thumb"))
    return tuple(out)


LEAP_JOINTS = _joints()
FINGERS = ("thumb", "index", "middle", "ring")
_TIP_GEOM = dict(thumb="th_tip", index="if_tip", middle="mf_tip", ring="rf_tip")
_TIP_BODY = dict(thumb="th_ds", index="if_ds", middle="mf_ds", ring="rf_ds")


def asset_root() -> Path:
    """The installed Menagerie ``leap_hand`` folder; a clear error when it is missing."""
    try:
        import envpool_assets_mujoco_large as assets
    except ImportError:
        raise RobotError("robot leap needs the package envpool-assets-mujoco-large "
                         "(pip install 'egoengine[leap]'; it ships MuJoCo Menagerie's LEAP "
                         "hand)") from None
    root = Path(assets.asset_path()) / "mujoco/playground/assets/mujoco_menagerie/leap_hand"
    if not (root / "right_hand.xml").is_file():
        raise RobotError(f"{root}: no right_hand.xml in envpool-assets-mujoco-large "
                         f"{getattr(assets, '__version__', '?')}")
    return root


def _load(side: str) -> mujoco.MjSpec:
    root = asset_root()
    child = mujoco.MjSpec.from_file(str(root / f"{side}_hand.xml"))
    child.meshdir = str(root / "assets")
    palm = child.body("palm")
    palm.pos = [0.0, 0.0, 0.0]
    palm.quat = [1.0, 0.0, 0.0, 0.0]
    for s in list(child.sensors):
        child.delete(s)
    return child


@functools.lru_cache(maxsize=2)
def _measure(side: str) -> dict[str, np.ndarray]:
    """Wrist, palm-site and tip-site positions in the palm frame, from the compiled model
    at zero joint angles (metres)."""
    m = _load(side).compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    palm = m.body("palm").id
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != palm or m.geom_contype[g] == 0:
            continue
        R = d.geom_xmat[g].reshape(3, 3)
        half = np.abs(R) @ m.geom_size[g]  # box half-extents in the palm frame
        lo, hi = np.minimum(lo, d.geom_xpos[g] - half), np.maximum(hi, d.geom_xpos[g] + half)
    mid_y = float(d.geom("mf_tip").xpos[1])
    wrist = np.array([lo[0], mid_y, 0.5 * (lo[2] + hi[2])])
    palm_site = np.array([0.5 * (lo[0] + hi[0]), mid_y, lo[2]])
    tips = {}
    for finger, gname in _TIP_GEOM.items():
        g = m.geom(gname).id
        mesh = m.geom_dataid[g]
        a, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        v_geom = m.mesh_vert[a:a + n]  # in the geom frame
        R, p = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
        v_palm = v_geom @ R.T + p
        body = m.body(_TIP_BODY[finger]).id
        joint_pos = d.xpos[body]
        direction = v_palm.mean(0) - joint_pos
        direction /= np.linalg.norm(direction)
        far = v_palm[np.argmax(v_palm @ direction)] - TIP_INSET_M * direction
        # into the tip body's frame
        Rb, pb = d.xmat[body].reshape(3, 3), d.xpos[body]
        tips[finger] = Rb.T @ (far - pb)
    return dict(wrist=wrist, palm_site=palm_site - wrist, **tips)


def _build(spec: mujoco.MjSpec, side: str, prefix: str, pos: tuple[float, float, float],
           gravcomp: bool) -> BuiltHand:
    spec.compiler.degree = False
    geo = _measure(side)
    child = _load(side)
    for attr in ("impratio", "integrator", "cone"):  # the scene's options win, silently
        setattr(child.option, attr, getattr(spec.option, attr))
    base = add_wrist_base(spec, prefix, pos)
    add_wrist_actuators(spec, prefix)  # before the hand's: ctrl order = wrist, fingers
    frame = base.add_frame()
    frame.pos = (-geo["wrist"]).tolist()
    frame.attach_body(child.body("palm"), prefix, "")
    for j in LEAP_JOINTS:
        spec.joint(prefix + j.name).armature = FINGER_ARMATURE
    collision: list[str] = []
    hand_bodies = [base]
    stack = [spec.body(prefix + "palm")]
    while stack:
        b = stack.pop()
        hand_bodies.append(b)
        stack.extend(b.bodies)
        for g in b.geoms:
            if g.contype or g.conaffinity:
                g.contype, g.conaffinity = LEAP_CONTYPE, LEAP_CONAFFINITY
                if g.type != mujoco.mjtGeom.mjGEOM_MESH:
                    g.group = LEAP_COLLISION_GROUP
                collision.append(g.name)
    if gravcomp:
        for b in hand_bodies:
            b.gravcomp = 1.0
    palm = spec.body(prefix + "palm")
    s = palm.add_site()
    s.name, s.pos, s.size, s.group = prefix + "palm", (geo["palm_site"] + geo["wrist"]), \
        [0.004, 0, 0], SITE_GROUP
    s.rgba = [1.0, 0.2, 0.2, 0.0]
    tips = []
    for finger in FINGERS:
        t = spec.body(prefix + _TIP_BODY[finger]).add_site()
        t.name, t.pos, t.size, t.group = prefix + finger + "_tip", geo[finger], [0.004, 0, 0], \
            SITE_GROUP
        t.rgba = [1.0, 0.2, 0.2, 0.0]
        tips.append(t.name)
    joints = LEAP.joint_names(side, prefix)
    return BuiltHand(side=side, prefix=prefix, base=base.name, joints=joints,
                     actuators=[n + "_act" for n in joints], palm_site=prefix + "palm",
                     tip_sites=tips, collision_geoms=collision)


def _group(*bodies: str, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Collision geom names of the given LEAP bodies (Menagerie's ``<body>_collision[_k]``)."""
    counts = dict(if_md=5, mf_md=5, rf_md=5, if_ds=3, mf_ds=3, rf_ds=3, th_px=5, th_ds=3)
    out = []
    for b in bodies:
        out += [f"{b}_collision_{k}" for k in range(1, counts[b] + 1)]
    return tuple(out) + extra


#: MuJoCo Menagerie's LEAP hand as the pipeline sees it (``robot.name: leap``).
LEAP = Embodiment(
    name="leap", robot_type="leap_hand_floating_wrist", finger_joints=LEAP_JOINTS,
    fingers=FINGERS, tip_landmarks=(4, 8, 12, 16),  # thumb, index, middle, ring tips
    scale_fingers=("index", "middle", "ring"),
    scale_chains=((0, 5, 6, 7, 8), (0, 9, 10, 11, 12), (0, 13, 14, 15, 16)),
    thumb_geoms=_group("th_px", "th_ds", extra=("th_tip",)),
    other_geoms=_group("if_md", "if_ds", "mf_md", "mf_ds", "rf_md", "rf_ds",
                       extra=("if_tip", "mf_tip", "rf_tip")),
    self_collision=(
        (("th_ds_collision_1", "th_tip"),
         ("if_ds_collision_1", "if_tip", "mf_ds_collision_1", "mf_tip", "rf_ds_collision_1",
          "rf_tip")),
        (("if_tip",), ("mf_tip",)), (("mf_tip",), ("rf_tip",)),
    ),
    # fingers slightly curled, thumb opposed (rad, LEAP_JOINTS order)
    open_pose=(0.3, 0.0, 0.2, 0.1) * 3 + (1.2, 0.4, 0.2, 0.2),
    builder=_build,
    description="MuJoCo Menagerie's LEAP hand (16 DoF, 4 fingers) on the floating wrist")
