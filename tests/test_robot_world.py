"""The robot world (engine/sim/robot_world.py): the synthetic world of (task, seed) with the
robot hand in the human's place — its columns are the store's, a do-nothing robot fails,
a scripted grasp moves the object through real physics, replay renders every frame."""

from __future__ import annotations

import numpy as np
import pytest

from engine.config import SynthConfig
from engine.robots import XHAND, wrist_pose, wrist_qpos
from engine.sim.robot_world import RobotWorld, RobotWorldError
from engine.synth.generate import simulate_episode

TINY = SynthConfig(width=96, height=72, preview=False, write_stereo=False)


@pytest.fixture(scope="module")
def mustard() -> RobotWorld:
    w = RobotWorld("mustard", 0, TINY)
    yield w
    w.close()


def plan_controls(w: RobotWorld, close_frac: float = 0.7) -> np.ndarray:
    """A scripted grasp: the wrist follows the human's planned wrist path (sim frame), the
    fingers close while the plan holds the object. [n_frames - 1, nu]."""
    T = w.T_sim_world
    closed = w.robot.open_q + close_frac * (w.robot.upper[6:] - w.robot.open_q)
    rows = []
    for k in range(1, w.n_frames):
        t = k / w.fps
        p, R, _ = w.draw.plan(t)
        hold = w.draw.plan.phase(t) in ("close", "settle", "lift", "transport", "lower")
        q = wrist_qpos(T[:3, :3] @ p + T[:3, 3], T[:3, :3] @ R)
        rows.append(np.concatenate([q, closed if hold else w.robot.open_q]))
    ctrl = np.array(rows)
    ctrl[:, 3:6] = np.unwrap(ctrl[:, 3:6], axis=0)
    return ctrl


def test_the_world_is_the_human_episodes_and_its_columns_the_stores(mustard: RobotWorld
                                                                    ) -> None:
    human = simulate_episode("mustard", 0, TINY)  # the human episode of this seed
    np.testing.assert_array_equal(mustard.T_world_cam, human.T_world_cam)
    assert mustard.n_frames == human.n
    for o, h in zip(mustard.setup.objects, human.setup.objects):
        np.testing.assert_array_equal(o.T_world_obj, h.T_world_obj)
    # the commit stage writes robot.proprio_names(side) / action_names(side)
    assert mustard.proprio_names == XHAND.proprio_names("right")
    assert mustard.action_names == XHAND.action_names("right")
    assert mustard.robot_type == XHAND.robot_type and mustard.nu == XHAND.nu
    mustard.check_columns(XHAND.robot_type, XHAND.proprio_names("right"),
                          XHAND.action_names("right"), "model-x")
    with pytest.raises(RobotWorldError, match="model-x: proprio_names .* not the world's"):
        mustard.check_columns(XHAND.robot_type, XHAND.proprio_names("left"),
                              XHAND.action_names("right"), "model-x")
    with pytest.raises(RobotWorldError, match="model-x: robot_type 'other'"):
        mustard.check_columns("other", [], [], "model-x")
    # the start pose: the human's planned wrist at t = 0 in the sim frame, fingers open
    mustard.reset()
    q = mustard.proprio()
    np.testing.assert_allclose(q, mustard.start_q, atol=1e-9)
    p_w, R_w, _ = human.plan(0.0)
    p, R = wrist_pose(q[:6])
    T_ws = mustard.T_world_sim
    np.testing.assert_allclose(T_ws[:3, :3] @ p + T_ws[:3, 3], p_w, atol=1e-9)
    np.testing.assert_allclose(T_ws[:3, :3] @ R, R_w, atol=1e-9)
    # the rendered frame is the camera's: the robot is in view at frame 0
    rgb = mustard.render(0)
    assert rgb.shape == (72, 96, 3) and rgb.dtype == np.uint8 and rgb.std() > 5
    with pytest.raises(RobotWorldError, match=r"expected \[18\]"):
        mustard.step(np.zeros(5))
    with pytest.raises(RobotWorldError, match="not finite"):
        mustard.step(np.full(18, np.nan))


def test_do_nothing_fails_mustard(mustard: RobotWorld) -> None:
    hold = np.tile(mustard.start_q, (mustard.n_frames - 1, 1))
    r = mustard.replay(hold, render=False)
    assert r.frames is None and len(r.proprio) == mustard.n_frames
    pos = r.record.object_poses["mustard"][:, :3, 3]
    assert np.abs(pos - pos[0]).max() < 0.002  # the bottle stays where it was
    assert r.success["success"] is False and r.success["criteria"]["lifted_m"] < 0.002
    assert not r.record.human_contact["mustard"].any()
    np.testing.assert_allclose(r.proprio[-1], mustard.start_q, atol=1e-3)


def test_a_scripted_grasp_lifts_the_bottle_and_replay_renders_every_frame(
        mustard: RobotWorld) -> None:
    ctrl = plan_controls(mustard)
    r = mustard.replay(ctrl, render=True)
    assert r.frames is not None and r.frames.shape == (mustard.n_frames, 72, 96, 3)
    lift = r.record.object_poses["mustard"][:, 2, 3] - r.record.object_poses["mustard"][0, 2, 3]
    assert lift.max() > 0.05, lift.max()  # physics: the robot's fingers carry the bottle
    assert r.success["criteria"]["lifted_m"] == pytest.approx(lift.max())
    touched = r.record.finger_contact["mustard"]
    assert r.record.human_contact["mustard"].any() and touched[:, 0].any()  # the thumb
    assert touched[:, 1:5].any()  # and another finger
    # rendering does not change the physics
    again = mustard.replay(ctrl[:80], render=False)
    np.testing.assert_array_equal(again.record.object_poses["mustard"],
                                  r.record.object_poses["mustard"][:81])


def test_another_embodiment_takes_the_humans_place() -> None:
    """Any registered hand: the LEAP hand's columns, its start pose held, 4 fingers + palm
    in the contact groups."""
    from engine.robots import get_robot

    leap = get_robot("leap")
    with RobotWorld("drawer", 1, TINY, "leap") as w:
        assert (w.proprio_names, w.action_names, w.robot_type) == \
            (leap.proprio_names("right"), leap.action_names("right"), leap.robot_type)
        r = w.replay(np.tile(w.start_q, (20, 1)))
        assert r.frames is not None and r.frames.shape == (21, 72, 96, 3)
        np.testing.assert_allclose(r.proprio[-1], w.start_q, atol=1e-3)
        groups = set(w._geom_group[w._geom_group >= 0].tolist())
        assert groups == {0, 1, 2, 3, 5}  # thumb, index, middle, ring, palm: no pinky
