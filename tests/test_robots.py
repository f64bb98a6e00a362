"""The XHand model (engine.robots.xhand): public joint list, holding a pose, mirror symmetry,
no self-collision at rest, primitive-only geometry, wrist-pose convention. Runs in ~2 s."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.robots import xhand as X
from engine.robots.xhand import (
    XHAND_COLLISION_GEOM_GROUP,
    XHAND_CONAFFINITY,
    XHAND_CONTYPE,
    XHAND_JOINTS,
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

# The public XHand joint list (rad) and efforts (N·m), written out independently.
PUBLIC = {
    "thumb_bend": (0.0, 1.83, 1.1), "thumb_rota1": (-1.05, 1.57, 1.1),
    "thumb_rota2": (-0.175, 1.83, 0.4), "index_bend": (-0.175, 0.175, 1.1),
    "index_joint1": (0.0, 1.92, 1.1), "index_joint2": (0.0, 1.92, 0.4),
    "mid_joint1": (0.0, 1.92, 1.1), "mid_joint2": (0.0, 1.94, 0.4),
    "ring_joint1": (0.0, 1.92, 1.1), "ring_joint2": (0.0, 1.92, 0.4),
    "pinky_joint1": (0.0, 1.92, 1.1), "pinky_joint2": (0.0, 1.92, 0.4),
}
HANDS = {"right": ["right_"], "left": ["left_"], "bimanual": ["left_", "right_"]}
MID_POSE = np.array([j.mid for j in XHAND_JOINTS])
FINGER_INDEX = {f: i for i, f in enumerate(X.FINGERS)}  # row in _local_sites


@pytest.fixture(scope="module")
def models():
    return {v: xhand_spec(v).compile() for v in HANDS}


def _hand_geoms(model, prefix=""):
    return [i for i in range(model.ngeom)
            if model.geom(i).name.startswith(prefix) and model.geom(i).name != "floor"]


def _set_pose(model, data, prefix, fingers, wrist=None):
    for name, v in zip(finger_joint_names(prefix), fingers):
        data.joint(name).qpos[0] = v
    if wrist is not None:
        for name, v in zip(wrist_joint_names(prefix), wrist):
            data.joint(name).qpos[0] = v


@pytest.mark.parametrize("variant", list(HANDS))
def test_joint_ranges_and_efforts_match_the_public_list(models, variant):
    model = models[variant]
    assert [j.name for j in XHAND_JOINTS] == list(PUBLIC)
    assert model.nu == model.njnt == 18 * len(HANDS[variant])
    for p in HANDS[variant]:
        for name, (lo, hi, effort) in PUBLIC.items():
            j = model.joint(p + name)
            assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
            assert model.jnt_limited[j.id] == 1
            assert tuple(j.range) == (lo, hi), name
            a = model.actuator(p + name + "_act")
            assert model.actuator_trnid[a.id, 0] == j.id
            assert model.actuator_forcelimited[a.id] == 1
            assert tuple(a.forcerange) == (-effort, effort), name
            assert tuple(a.ctrlrange) == (lo, hi), name
        # ctrl order = qpos order: 6 wrist then 12 finger actuators per hand
        ids = [model.actuator(n).id for n in actuator_names(p)]
        assert ids == list(range(ids[0], ids[0] + 18))
        qadr = [model.jnt_qposadr[model.actuator_trnid[i, 0]] for i in ids]
        assert qadr == list(range(qadr[0], qadr[0] + 18))
        types = [model.joint(n).type[0] for n in wrist_joint_names(p)]
        assert types == [mujoco.mjtJoint.mjJNT_SLIDE] * 3 + [mujoco.mjtJoint.mjJNT_HINGE] * 3


@pytest.mark.parametrize("gravcomp", [True, False])
def test_holds_a_commanded_pose_with_a_half_kilo_load(gravcomp):
    """Mid-range fingers + a tilted wrist for 2 s under gravity, 0.5 kg hanging at the palm."""
    model = xhand_spec("right", gravcomp=gravcomp).compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    target = model.qpos0.copy()
    target[:6] = [0.05, -0.03, 0.35, 0.3, -0.2, 0.5]
    target[6:] = MID_POSE
    data.ctrl[:] = ctrl_from_qpos(model, target)
    base = model.body("right_base").id
    sites = tip_site_names() + ["right_palm"]
    n = int(round(2.0 / model.opt.timestep))
    at_1s = None
    for k in range(n):
        mujoco.mj_kinematics(model, data)
        force = np.array([0.0, 0.0, -9.81 * 0.5])
        arm = data.site("right_palm").xpos - data.xipos[base]
        data.xfrc_applied[base] = np.concatenate([force, np.cross(arm, force)])
        mujoco.mj_step(model, data)
        if k == n // 2 - 1:
            at_1s = np.array([data.site(s).xpos for s in sites])
    err = data.qpos - target
    assert np.abs(err[6:]).max() < 0.02
    assert np.abs(err[:3]).max() < 0.002
    assert np.abs(err[3:6]).max() < 0.01
    drift = np.linalg.norm(np.array([data.site(s).xpos for s in sites]) - at_1s, axis=1)
    assert drift.max() < 0.001
    assert data.ncon == 0


def _local_sites(model, data, prefix):
    pos, rot = wrist_pose([data.joint(n).qpos[0] for n in wrist_joint_names(prefix)])
    return np.array([rot.T @ (data.site(s).xpos - pos)
                     for s in tip_site_names(prefix) + [prefix + "palm"]])


def test_left_is_the_mirror_image_of_right(models):
    rng = np.random.default_rng(0)
    lo = np.array([j.lower for j in XHAND_JOINTS])
    hi = np.array([j.upper for j in XHAND_JOINTS])
    right, left = models["right"], models["left"]
    bim = models["bimanual"]
    dr, dl, db = mujoco.MjData(right), mujoco.MjData(left), mujoco.MjData(bim)
    for _ in range(5):
        fingers = rng.uniform(lo, hi)
        wrist = np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(-1.0, 1.0, 3)])
        for m, d, prefixes in ((right, dr, ["right_"]), (left, dl, ["left_"]),
                               (bim, db, ["left_", "right_"])):
            for p in prefixes:
                _set_pose(m, d, p, fingers, wrist)
            mujoco.mj_kinematics(m, d)
        mirror = np.array([1.0, -1.0, 1.0])
        r = _local_sites(right, dr, "right_")
        assert np.allclose(_local_sites(left, dl, "left_") * mirror, r, atol=1e-6)
        assert np.allclose(_local_sites(bim, db, "left_") * mirror, r, atol=1e-6)
        assert np.allclose(_local_sites(bim, db, "right_"), r, atol=1e-6)


@pytest.mark.parametrize("side", ["right", "left"])
def test_positive_angles_flex_toward_the_palm(models, side):
    model, p = models[side], side + "_"
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    rest = _local_sites(model, data, p)
    for k, j in enumerate(XHAND_JOINTS):
        if j.name.endswith(("joint1", "joint2")):
            q = np.zeros(12)
            q[k] = 0.5
            _set_pose(model, data, p, q)
            mujoco.mj_kinematics(model, data)
            tip = FINGER_INDEX[j.finger]
            assert _local_sites(model, data, p)[tip, 2] < rest[tip, 2] - 0.01, j.name
    # index_bend > 0 and the thumb (rest) point toward the thumb side (+y right, −y left)
    sign = 1.0 if side == "right" else -1.0
    assert sign * rest[0, 1] > 0.09
    q = np.zeros(12)
    q[3] = 0.175
    _set_pose(model, data, p, q)
    mujoco.mj_kinematics(model, data)
    assert sign * (_local_sites(model, data, p)[1, 1] - rest[1, 1]) > 0.01
    # thumb_bend swings the thumb in front of the palm (−z)
    q = np.zeros(12)
    q[0] = 1.5
    _set_pose(model, data, p, q)
    mujoco.mj_kinematics(model, data)
    assert _local_sites(model, data, p)[0, 2] < -0.08



@pytest.mark.parametrize("variant", list(HANDS))
@pytest.mark.parametrize("pose", ["rest", "open", "half_closed", "mid"])
def test_no_self_collision_at_named_poses(models, variant, pose):
    fingers = {"rest": X.REST_POSE, "open": X.OPEN_POSE, "half_closed": X.HALF_CLOSED_POSE,
               "mid": MID_POSE}[pose]
    model = models[variant]
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for p in HANDS[variant]:
        _set_pose(model, data, p, fingers)
    mujoco.mj_forward(model, data)
    hand = set(_hand_geoms(model))
    pairs = [(model.geom(c.geom1).name, model.geom(c.geom2).name)
             for c in data.contact[:data.ncon] if c.geom1 in hand or c.geom2 in hand]
    assert pairs == []


@pytest.mark.parametrize("variant", list(HANDS))
def test_only_primitive_geoms_and_collision_bits(models, variant):
    model = models[variant]
    assert model.nmesh == 0 and model.nhfield == 0
    allowed = {int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CAPSULE),
               int(mujoco.mjtGeom.mjGEOM_SPHERE)}
    ids = _hand_geoms(model)
    assert len(ids) == 13 * len(HANDS[variant])  # 12 collision + 1 visual flange
    colliding = 0
    for i in ids:
        assert int(model.geom_type[i]) in allowed, model.geom(i).name
        if model.geom_contype[i] or model.geom_conaffinity[i]:
            colliding += 1
            assert model.geom_group[i] == XHAND_COLLISION_GEOM_GROUP
            assert model.geom_contype[i] == XHAND_CONTYPE
            assert model.geom_conaffinity[i] == XHAND_CONAFFINITY
        else:
            assert model.geom_group[i] != XHAND_COLLISION_GEOM_GROUP
    assert colliding == 12 * len(HANDS[variant])  # palm + 3 thumb + 4 × 2 finger links
    assert model.geom_type[model.geom("floor").id] == mujoco.mjtGeom.mjGEOM_PLANE
    # the hand collides with itself and synth objects/table (contype 1), not the human hand
    from engine.synth.hand import HAND_CONAFFINITY, HAND_CONTYPE, OBJECT_CONTYPE
    assert XHAND_CONTYPE & XHAND_CONAFFINITY
    assert OBJECT_CONTYPE & XHAND_CONAFFINITY
    assert not (XHAND_CONTYPE & HAND_CONAFFINITY) and not (HAND_CONTYPE & XHAND_CONAFFINITY)


def test_wrist_joints_are_the_wrist_pose_and_sites_exist(models):
    model = models["right"]
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    for _ in range(5):
        pos = rng.uniform(-0.5, 0.5, 3)
        rot = Rotation.random(random_state=rng).as_matrix()
        q6 = wrist_qpos(pos, rot)
        _set_pose(model, data, "right_", np.zeros(12), q6)
        mujoco.mj_kinematics(model, data)
        b = data.body("right_base")
        assert np.allclose(b.xpos, pos, atol=1e-9)
        assert np.allclose(b.xmat.reshape(3, 3), rot, atol=1e-9)
        p2, r2 = wrist_pose(q6)
        assert np.allclose(p2, pos) and np.allclose(r2, rot)
    # the palm site is the palm centre on the palmar surface (hand frame)
    mujoco.mj_resetData(model, data)
    mujoco.mj_kinematics(model, data)
    assert np.allclose(_local_sites(model, data, "right_")[-1], X.PALM_SITE)
    assert np.allclose(data.body("right_base").xpos, model.qpos0[:3])
    assert 1.0 < model.body_subtreemass[model.body("right_base").id] < 1.2


def test_build_into_an_existing_spec_with_a_custom_prefix():
    spec = mujoco.MjSpec()
    names = build_xhand(spec, "left", prefix="robot_", pos=(0.1, 0.2, 0.9), gravcomp=False)
    model = spec.compile()
    assert names.actuators == actuator_names("robot_") == [model.actuator(i).name
                                                           for i in range(model.nu)]
    assert names.tip_sites == tip_site_names("robot_")
    assert np.allclose(model.qpos0[:3], (0.1, 0.2, 0.9))
    assert np.all(model.body_gravcomp == 0)
    with pytest.raises(ValueError):
        build_xhand(mujoco.MjSpec(), "middle")
    with pytest.raises(ValueError):
        xhand_spec("trimanual")
