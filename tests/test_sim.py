"""engine.sim: scene assembly, the CPU rollout backend, the objective and the metrics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from engine.config import ObjectiveConfig, SimConfig
from engine.sim import (CPURollout, EpisodeMetrics, SimObject, aggregate, build_scene,
                        classify_motion, make_variants, tracking_error, valid_steps)
from engine.sim.collision import CollisionError, convex_parts
from engine.sim.scene import SceneError

TABLE_Z = 0.70
FPS = 30.0


def poses_from(p: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
    T = np.repeat(np.eye(4)[None], len(p), axis=0)
    T[:, :3, 3] = p
    if R is not None:
        T[:, :3, :3] = R
    return T


def cube_object(name: str = "cube", steps: int = 30, lift_m: float = 0.0,
                xy=(0.6, 0.0)) -> SimObject:
    p = np.zeros((steps, 3))
    p[:, :2] = xy
    p[:, 2] = TABLE_Z + np.linspace(0.0, lift_m, steps)
    return SimObject(name, trimesh.creation.box((0.05, 0.05, 0.05)).apply_translation(
        [0, 0, 0.025]), poses_from(p))


def q_above(xy=(0.6, 0.0), height=0.2) -> np.ndarray:
    """Wrist above (x, y) at ``height`` over the table, palm down, fingers flat."""
    q = np.zeros(18)
    q[:3] = [xy[0] - 0.08, xy[1], TABLE_Z + height]
    return q


@pytest.fixture(scope="module")
def scene():
    cube = cube_object(lift_m=0.0)
    cube.tracked = True
    return build_scene([cube], TABLE_Z, q_above(), FPS, SimConfig(substeps=5))


def test_convex_parts_split_components() -> None:
    a = trimesh.creation.box((0.1, 0.02, 0.02))
    b = trimesh.creation.cylinder(0.02, 0.05).apply_translation([0.2, 0, 0])
    parts = convex_parts(trimesh.util.concatenate([a, b]), max_vertices=16)
    assert len(parts) == 2
    assert all(p.is_convex and len(p.vertices) <= 16 for p in parts)
    with pytest.raises(CollisionError, match="bad.obj"):
        convex_parts(trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]]),
                     source="bad.obj")


def test_box_collision_fits_each_component() -> None:
    import mujoco
    cube = cube_object()
    cube.tracked = True
    sc = build_scene([cube], TABLE_Z, q_above(), FPS, SimConfig(collision="box"))
    g = sc.model.geom("cube_col0")
    assert g.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    assert np.allclose(np.sort(g.size), 0.025, atol=1e-6)
    assert np.allclose(g.pos, [0, 0, 0.025], atol=1e-6)  # box centre in the object frame


def test_classify_motion() -> None:
    cfg = SimConfig()
    still = poses_from(np.tile([0.6, 0, TABLE_Z], (20, 1)))
    assert classify_motion(still, cfg)[0] == "fixed"
    line = poses_from(np.stack([np.full(20, 0.6), -np.linspace(0, 0.15, 20),
                                np.full(20, TABLE_Z)], 1))
    kind, axis, (lo, hi) = classify_motion(line, cfg)
    assert kind == "slide" and np.allclose(axis, [0, -1, 0], atol=1e-6)
    assert lo <= 0.0 and hi >= 0.15
    R = Rotation.from_euler("z", np.linspace(0, 1.0, 20)[:, None]).as_matrix()
    assert classify_motion(poses_from(line[:, :3, 3], R), cfg)[0] == "free"
    assert classify_motion(line, SimConfig(articulation="free"))[0] == "free"


def test_scene_sensors_and_errors(scene) -> None:
    m = scene.model
    assert scene.nu == 18 and scene.tracked == ["cube"]
    assert len(scene.thumb_sensors[0]) == 2 and len(scene.other_sensors[0]) == 8
    assert np.isclose(scene.timestep_s, 1 / (FPS * 5))
    assert np.isclose(m.body("cube").mass[0], 600.0 * 0.05 ** 3, rtol=1e-3)
    with pytest.raises(SceneError, match="no tracked object"):
        build_scene([cube_object()], TABLE_Z, q_above(), FPS)
    with pytest.raises(SceneError, match="no objects"):
        build_scene([], TABLE_Z, q_above(), FPS)


def test_cpu_rollout_holds_and_is_deterministic(scene) -> None:
    be = CPURollout(scene, threads=2)
    s0 = scene.initial_state()
    u = np.repeat(scene.qpos0[None, None, :18], 3, 0).repeat(12, 1)
    u[1, :, 2] += 0.01  # raise the wrist 1 cm
    tr = be.rollout(s0, u)
    assert tr.state.shape[:2] == (3, 12) and tr.obj_pos.shape == (3, 12, 1, 3)
    assert be.steps_simulated == 36
    # the hand holds its pose; the cube rests on the table
    assert np.abs(tr.qpos[0, -1, :18] - scene.qpos0[:18]).max() < 2e-3
    assert np.abs(tr.qpos[1, -1, 2] - (scene.qpos0[2] + 0.01)) < 2e-3
    assert np.abs(tr.obj_pos[0, -1, 0, 2] - TABLE_Z) < 2e-3
    # batch elements are independent and repeatable (one thread or two)
    again = be.rollout(s0, u[:1])
    assert np.array_equal(again.state[0], tr.state[0])
    one = CPURollout(scene, threads=1)
    assert np.array_equal(one.rollout(s0, u).state, tr.state)
    one.close()
    # chunked with the constraint warm start == in one go, bit for bit; without it (a
    # cold start from the saved state) the contacts are solved from zero again
    first = be.rollout(s0, u[:1, :6])
    assert first.warmstart.shape == (1, 6, scene.model.nv)
    assert np.isfinite(first.warmstart[:, -1]).all() and np.isnan(first.warmstart[:, 0]).all()
    second = be.rollout(first.state[0, -1], u[:1, 6:], None, first.final_warmstart)
    assert np.array_equal(second.state[0], tr.state[0, 6:])
    assert np.array_equal(second.obj_pos[0], tr.obj_pos[0, 6:])
    cold = be.rollout(first.state[0, -1], u[:1, 6:])
    assert not np.array_equal(cold.state[0], tr.state[0, 6:])
    # object poses: those of the state each control step ends in (mj_kinematics)
    d = mujoco.MjData(scene.model)
    b = scene.model.body("cube").id
    for t in range(12):
        mujoco.mj_setState(scene.model, d, tr.state[1, t], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_kinematics(scene.model, d)
        assert np.array_equal(tr.obj_pos[1, t, 0], d.xpos[b])
        assert np.array_equal(tr.obj_quat[1, t, 0], d.xquat[b])
    be.close()


def test_domain_randomised_variants(scene) -> None:
    v = make_variants(scene, 4, mass_scale=(0.8, 1.2), margin_m=(-0.005, 0.005), seed=1)
    b = scene.model.body("cube").id
    assert v[0] is scene.model and len(v) == 4
    masses = [m.body_mass[b] for m in v[1:]]
    assert all(0.8 * v[0].body_mass[b] <= x <= 1.2 * v[0].body_mass[b] for x in masses)
    assert len(set(masses)) == 3
    be = CPURollout(scene, threads=1, variants=v)
    tr = be.rollout(scene.initial_state(), np.repeat(scene.qpos0[None, None, :18], 4, 0)
                    .repeat(3, 1), variant=np.arange(4))
    assert tr.batch == 4
    be.close()


def test_finger_contacts_are_detected(scene) -> None:
    """Flat fingers lowered onto the cube's top face: the other-finger flag turns on, the
    thumb flag (the thumb lies beside the palm) stays off; nothing before touch-down."""
    be = CPURollout(scene, threads=1)
    q = q_above(height=0.10)
    q[0] = 0.6 - 0.13  # proximal phalanges over the cube, the palm short of it
    T = 30
    u = np.repeat(q[None], T, 0)
    u[:, 2] = TABLE_Z + 0.05 + 0.0105 - 0.003
    u[:20, 2] = np.linspace(q[2], u[-1, 2], 20)
    tr = be.rollout(scene.initial_state(qpos=np.concatenate([q, scene.qpos0[18:]])), u[None])
    other = tr.other_contact[0, :, 0]
    assert not other[:5].any() and other[-5:].all()
    assert not tr.thumb_contact[0, :, 0].any()
    be.close()


def test_tracking_error_and_termination() -> None:
    cfg = ObjectiveConfig(c_threshold=1.0, lambda_p_per_m2=400.0, lambda_r_per_rad2=1.0)
    ref_p = np.zeros((4, 1, 3))
    ref_q = np.tile([1.0, 0, 0, 0], (4, 1, 1))
    sim_p = ref_p[None].copy()
    sim_p[0, :, 0, 0] = [0.0, 0.03, 0.04, 0.06]
    sim_q = np.tile(ref_q[None], (1, 1, 1, 1))
    e, ep, eR = tracking_error(sim_p, sim_q, ref_p, ref_q, cfg)
    assert np.allclose(e[0], [0.0, 0.6, 0.8, 1.2])
    assert valid_steps(e, 1.0).tolist() == [3]
    rot = Rotation.from_euler("x", 0.5).as_quat()
    sim_q[0, 1, 0] = [rot[3], rot[0], rot[1], rot[2]]
    e, _, eR = tracking_error(sim_p, sim_q, ref_p, ref_q, cfg)
    assert np.isclose(eR[0, 1, 0], 0.5) and np.isclose(e[0, 1], np.hypot(0.6, 0.5))
    assert cfg.thresholds() == (0.05, 1.0)


def test_an_unstable_rollout_terminates_where_its_state_turns_nan() -> None:
    """A sample whose state goes non-finite (MuJoCo's rollout leaves NaN after an
    instability) ends there: τ stops before that step and its total stays finite, with
    the rotation-mimic term on (it raised on NaN wrist angles before)."""
    from engine.robots import XHAND
    from engine.sim.objective import score
    from engine.sim.rollout import Trajectory

    cfg = ObjectiveConfig(c_threshold=1.0, lambda_p_per_m2=400.0, lambda_r_per_rad2=1.0,
                          mimic_rot_weight_per_rad2=1.0, mimic_pos_weight_per_m2=0.2)
    B, T, K, nq = 2, 6, 1, XHAND.nq + 7
    state = np.zeros((B, T, 1 + 2 * nq))
    state[1, 3:, 1:1 + nq] = np.nan  # sample 1 goes unstable at step 3
    quat = np.tile([1.0, 0, 0, 0], (B, T, K, 1))
    traj = Trajectory(state, np.zeros((B, T, K, 3)), quat, np.zeros((B, T, K), bool),
                      np.zeros((B, T, K), bool), nq)
    ref_ctrl = np.zeros((T, XHAND.nq))  # one position actuator per robot joint
    s = score(traj, np.zeros((B, T, ref_ctrl.shape[1])), np.zeros((T, K, 3)), quat[0],
              ref_ctrl, np.zeros(K), np.zeros(K, bool), np.zeros(ref_ctrl.shape[1]), cfg,
              robot=XHAND)
    assert s.tau.tolist() == [T, 3]
    assert np.isfinite(s.total).all() and s.total[0] > s.total[1]
    assert valid_steps(np.array([[0.1, np.nan, 0.1]]), 1.0).tolist() == [1]


def test_metrics_as_in_the_appendix() -> None:
    C = 1.0
    a = EpisodeMetrics(steps=100, tau=100, reward=80.0, c=C, sim_steps=5000, physics_steps=0)
    b = EpisodeMetrics(steps=50, tau=10, reward=5.0, c=C, sim_steps=999, physics_steps=0)
    c = EpisodeMetrics(steps=300, tau=300, reward=150.0, c=C, sim_steps=300, physics_steps=0)
    agg = aggregate([a, b, c])
    assert agg["sr"] == pytest.approx(2 / 3)
    assert agg["step"] == pytest.approx((1 + 0.2 + 1) / 3)
    assert agg["reward"] == pytest.approx((0.8 + 0.1 + 0.5) / 3)
    # Cost: simulator steps over successful trajectories / their timesteps (b not counted)
    assert agg["cost"] == pytest.approx((5000 + 300) / (100 + 300))
    assert b.as_dict()["cost"] is None and a.as_dict()["cost"] == 50.0
    assert aggregate([b])["cost"] is None


def test_rotation_error_modulo_symmetry() -> None:
    from engine.sim.objective import symmetric_angle

    def q(R):
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        return np.array([w, x, y, z])
    spin = q(Rotation.from_euler("z", 1.3).as_matrix())
    tilt = q(Rotation.from_euler("xz", [0.4, 2.0]).as_matrix())
    ident = np.array([1.0, 0, 0, 0])
    assert np.isclose(symmetric_angle(spin, ident, "none"), 1.3)
    assert np.isclose(symmetric_angle(spin, ident, "z"), 0.0, atol=1e-7)  # spin unobservable
    assert np.isclose(symmetric_angle(tilt, ident, "z"), 0.4)
    quarter = q(Rotation.from_euler("z", np.pi / 2 + 0.1).as_matrix())
    assert np.isclose(symmetric_angle(quarter, ident, "z4"), 0.1)


def test_solver_contact_set() -> None:
    """sim.contacts=solver: the hand touches the tracked object and the table, never the
    floor, the fixed scenery or itself; the tracked object rests on table and scenery."""
    cube = cube_object(lift_m=0.05)
    cube.tracked = True
    plate = cube_object("plate", xy=(0.45, 0.1))
    plate.joint = "fixed"
    sc = build_scene([cube, plate], TABLE_Z, q_above(), FPS,
                     SimConfig(substeps=5, contacts="solver"))
    m = sc.model

    def collide(a: str, b: str) -> bool:
        ga, gb = m.geom(a).id, m.geom(b).id
        return bool(m.geom_contype[ga] & m.geom_conaffinity[gb]
                    or m.geom_contype[gb] & m.geom_conaffinity[ga])
    hand = [m.geom(int(g)).name for g in np.concatenate([sc.thumb_geoms, sc.other_geoms])]
    cube_g, plate_g = m.geom("cube_col0").name, m.geom("plate_col0").name
    assert all(collide(h, cube_g) and collide(h, "table") for h in hand)
    assert not any(collide(h, plate_g) or collide(h, "floor") for h in hand)
    assert not any(collide(a, b) for a in hand for b in hand if a != b)
    assert collide(cube_g, "table") and collide(cube_g, plate_g)
    assert not collide(plate_g, "table") and not collide(cube_g, "floor")
    # the default keeps every pair (finger-finger included)
    full = build_scene([cube, plate], TABLE_Z, q_above(), FPS, SimConfig(substeps=5)).model
    assert full.geom_contype[full.geom("floor").id] and full.geom_conaffinity[
        full.geom(hand[0]).id] & full.geom_contype[full.geom(hand[1]).id]


def test_mjx_imports_quietly_without_warp():
    """Without warp-lang, ``mujoco.mjx`` prints "Failed to import warp" on import (the
    control run shows the block works); ``import_mjx`` swallows exactly that."""
    import subprocess
    import sys

    block = "import sys; sys.modules['warp'] = None; "  # as if warp-lang were missing
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    loud = subprocess.run([sys.executable, "-c", block + "from mujoco import mjx"],
                          capture_output=True, text=True, env=env, check=True)
    assert "Failed to import warp" in loud.stdout
    quiet = subprocess.run(
        [sys.executable, "-c", block + "from engine.sim.mjx_import import import_mjx; "
         "print(import_mjx().__name__)"], capture_output=True, text=True, env=env, check=True)
    assert quiet.stdout == "mujoco.mjx\n"


def test_half_turn_symmetry_of_the_hammer():
    """The hammer (handle along x, head a vertical cylinder) is the same object after a
    half turn about its handle: its mesh is detected as ``x2``, and the objective, the
    truth-scored replay and the twin's measure count that flip as no error (a quarter
    turn still is one)."""
    from engine.sim.objective import symmetric_angle
    from engine.sim.true_replay import _rotation_error
    from engine.synth.objects import hammer
    from engine.twin import mesh_symmetry, rotation_error_deg

    mesh = hammer(np.random.default_rng(0)).mesh()
    assert mesh_symmetry(mesh, 0.03) == "x2" == mesh_symmetry(mesh)
    base = Rotation.from_euler("zyx", [0.7, -0.2, 0.4])
    flip = base * Rotation.from_euler("x", np.pi)
    quarter = base * Rotation.from_euler("x", np.pi / 2)
    wxyz = lambda r: np.roll(r.as_quat(), 1)  # noqa: E731
    assert symmetric_angle(wxyz(flip), wxyz(base), "x2") < 1e-6
    assert np.isclose(symmetric_angle(wxyz(flip), wxyz(base), "none"), np.pi)
    assert np.isclose(symmetric_angle(wxyz(quarter), wxyz(base), "x2"), np.pi / 2)
    R, Rf = base.as_matrix(), flip.as_matrix()
    assert _rotation_error(Rf, R, "x2") < 1e-6 and np.isclose(_rotation_error(Rf, R, "none"), np.pi)
    assert rotation_error_deg(Rf, R, "x2") < 1e-4
    assert np.isclose(rotation_error_deg(quarter.as_matrix(), R, "x2"), 90.0)
