"""The embodiment interface (engine/robots): the registry, the conventions every hand keeps
(joint / ctrl order, the hand frame, tip sites, contact geoms), the rule that no module
outside engine/robots/xhand.py slices the XHand's dimensions by number, and the LEAP hand
through retarget, all four solver modes, render and the convert flow into the store."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from engine.artifacts import RetargetArtifact
from engine.config import EngineConfig, SynthConfig, load_config
from engine.robots import GROUPS, WRIST_JOINTS, RobotError, get_robot, robot_names

REPO = Path(__file__).resolve().parents[1]
ROBOTS = ("xhand", "leap")


def _built(name: str, side: str, pos=(0.0, 0.0, 0.3)):
    robot = get_robot(name)
    spec = mujoco.MjSpec()
    names = robot.build(spec, side, pos=pos, gravcomp=False)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return robot, names, m, d


def test_registry_and_config() -> None:
    assert set(ROBOTS) <= set(robot_names())
    assert EngineConfig().robot.name == "xhand"
    assert load_config(None, ["robot.name=leap"]).robot.name == "leap"
    with pytest.raises(RobotError, match="unknown robot 'allegro'.*known: leap, xhand"):
        get_robot("allegro")
    with pytest.raises(Exception, match="unknown robot 'allegro'"):
        load_config(None, ["robot.name=allegro"])
    x = get_robot("xhand")
    assert (x.nq, x.n_fingers) == (18, 12)
    assert get_robot("leap").nq == 22
    assert set(x.groups) == set(GROUPS)
    with pytest.raises(RobotError, match="no group 'arm'"):
        x.group("arm")


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("side", ("right", "left"))
def test_every_hand_keeps_the_conventions(name: str, side: str) -> None:
    robot, names, m, d = _built(name, side)
    p = f"{side}_"
    # joints first in qpos, one position actuator per joint in the same order
    assert [m.joint(i).name for i in range(robot.nq)] == robot.joint_names(side)
    assert m.nq == m.nu == robot.nq
    assert [m.actuator(i).name for i in range(m.nu)] == robot.actuator_names(side)
    for i in range(m.nu):
        assert m.actuator_trnid[i, 0] == i and m.jnt_qposadr[i] == i
    assert robot.proprio_names(side)[:6] == [p + w for w in WRIST_JOINTS]
    # limits from the embodiment are the model's
    f = robot.group("fingers")
    np.testing.assert_allclose(m.jnt_range[f, 0], robot.lower[f], atol=1e-6)
    np.testing.assert_allclose(m.jnt_range[f, 1], robot.upper[f], atol=1e-6)
    # the hand frame: base at the wrist, fingers along +x, thumb toward +y on the right hand
    # and −y on the left one, fingers flex toward the palm (−z)
    base = d.body(names.base).xpos
    np.testing.assert_allclose(base, [0.0, 0.0, 0.3], atol=1e-9)
    tips = {fg: d.site(s).xpos - base for fg, s in zip(robot.fingers, names.tip_sites)}
    assert len(names.tip_sites) == len(robot.fingers) == len(robot.tip_landmarks)
    for fg in robot.fingers[1:]:
        assert tips[fg][0] > 0.12, (fg, tips[fg])  # distal, 12+ cm from the wrist
    assert (tips["thumb"][1] > 0.03) == (side == "right")
    assert (tips["thumb"][1] < -0.03) == (side == "left")
    palm = d.site(names.palm_site).xpos - base
    assert palm[2] < 0 and palm[0] > 0  # on the palmar face, distal of the wrist
    q = np.zeros(m.nq)
    q[:3] = (0.0, 0.0, 0.3)
    q[f] = np.clip(0.8, robot.lower[f], robot.upper[f])
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    middle = names.tip_sites[robot.fingers.index("middle")]
    assert d.site(middle).xpos[2] - base[2] < tips["middle"][2] - 0.03
    # contact geoms exist and collide with objects (contype 1 & our conaffinity)
    for g in robot.thumb_geom_names(p) + robot.other_geom_names(p):
        gid = m.geom(g).id
        assert m.geom_conaffinity[gid] & 1 and m.geom_contype[gid] == 4
    for a, b in robot.collision_pairs(p):
        for g in a + b:
            m.geom(g)


def test_no_numeric_xhand_slices_outside_its_module() -> None:
    """The issue's grep: every module reads the hand's dimensions by name."""
    pat = re.compile(r":18\]|6:18|// ?18\b|1:19\b|\[:, :12\]")
    hits = []
    for path in sorted((REPO / "engine").rglob("*.py")):
        if path == REPO / "engine" / "robots" / "xhand.py":
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if pat.search(line):
                hits.append(f"{path.relative_to(REPO)}:{k}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_noise_sigma_by_group() -> None:
    from engine.robots.base import Embodiment
    leap = get_robot("leap")
    s = leap.noise_sigma(0.01, 0.05, 0.1, hands=2)
    assert s.shape == (44,)
    np.testing.assert_allclose(s[:6], [0.01] * 3 + [0.05] * 3)
    np.testing.assert_allclose(s[6:22], 0.1)
    scaled = Embodiment(**{**leap.__dict__, "noise_scale": {"fingers": 2.0}})
    np.testing.assert_allclose(scaled.noise_sigma(0.01, 0.05, 0.1)[6:], 0.2)
    with pytest.raises(RobotError, match="unknown noise_scale groups"):
        Embodiment(**{**leap.__dict__, "noise_scale": {"elbow": 2.0}})


# ------------------------------------------------------------------ LEAP through the chain


@pytest.fixture(scope="module")
def leap_case(tmp_path_factory):
    """A short mustard episode (given object poses), its twin and its LEAP retargeting."""
    from engine.episode import read_episode
    from engine.retarget.cli_entry import run_retarget
    from engine.synth.generate import synthesize
    from engine.twin import build_twin, write_twin

    root = tmp_path_factory.mktemp("leap")
    ep = root / "mustard"
    synthesize("mustard", 0, ep, SynthConfig(width=96, height=72, preview=False,
                                             write_stereo=False, write_object_poses=True),
               seconds=5.7)
    write_twin(build_twin(read_episode(ep)), root / "twin")
    summary = run_retarget(ep, root / "retarget", load_config(None, [
        "retarget.overlay_video=false"]).retarget, validate=False, robot="leap")
    return root, summary


def test_leap_retarget(leap_case) -> None:
    root, s = leap_case
    assert s["robot"] == "leap"
    h = s["hands"]["right"]
    assert h["joint_limit_violations"] == 0 and h["self_collisions"] == 0
    assert h["tip_err_median_m"] < 0.03, h  # the LEAP is larger than a hand: scaled tips
    art = RetargetArtifact.read(root / "retarget")
    h = art.hands["right"]
    assert art.robot == "leap" and h.q_ref.shape[1] == 22
    assert h.tip_pos_m.shape[1] == 4  # thumb, index, middle, ring
    assert h.joint_names[6] == "right_if_mcp"


@pytest.mark.parametrize("mode", ("replay", "mpc", "rl", "adaptive"))
def test_leap_every_solver_mode(leap_case, mode: str) -> None:
    from engine.sim import CPURollout, load_problem
    from engine.solve import solve

    root, _ = leap_case
    cfg = load_config(None, ["solve.mpc.samples=8", "solve.mpc.iterations=2",
                             "solve.rl.envs=8", "solve.rl.iterations=1", "solve.threads=2",
                             "solve.preview=false", "solve.retries=0"])
    pb = load_problem(root / "mustard", root / "twin", root / "retarget", cfg, max_steps=40)
    assert pb.scene.robot.name == "leap" and pb.scene.nu == 22
    be = CPURollout(pb.scene, threads=2)
    res = solve(pb, be, cfg.solve, mode=mode)
    be.close()
    assert res.ctrl.shape[1] == 22
    assert 0 < res.metrics.tau <= 40
    assert res.metrics.sim_steps >= res.metrics.tau


def test_retarget_for_another_robot_is_refused(leap_case) -> None:
    """A retarget artifact of the LEAP cannot be read as an XHand's (shape check)."""
    from engine.sim import SceneError, load_problem

    root, _ = leap_case
    bad = root / "retarget_bad"
    art = RetargetArtifact.read(root / "retarget")
    art.robot = "xhand"
    art.write(bad)
    with pytest.raises(SceneError, match="the xhand has 18 joints"):
        load_problem(root / "mustard", root / "twin", bad)


@pytest.mark.slow
def test_leap_through_the_convert_flow(leap_case, tmp_path: Path) -> None:
    """ingest → twin → retarget → solve → render → commit with robot.name=leap; the store
    records the robot and the names of every proprio / action dimension. (Solve in Replay:
    the LEAP's MPC, RL and adaptive solves are test_leap_every_solver_mode's.)"""
    from engine.store.store import DatasetStore
    from flows.convert import ConvertParams, convert

    root, _ = leap_case
    ep = root / "mustard"  # the flow only reads the episode folder
    store = tmp_path / "store"
    params = ConvertParams(videos=[str(ep)], store=str(store), retries=0, overrides=[
        "robot.name=leap", "solve.mode=replay", "solve.preview=false",
        "retarget.overlay_video=false", "visual.preview=false", "visual.measure=false"])
    rows = convert(params, return_state=True).result(raise_on_failure=False)
    assert [r["status"] for r in rows] == ["ok"], rows
    info = DatasetStore(store).info()["episodes"][0]
    leap = get_robot("leap")
    assert info["robot_type"] == leap.robot_type
    assert info["proprio_names"] == leap.proprio_names("right")
    assert info["action_names"] == leap.action_names("right")
    reader = DatasetStore(store).open_episode(info["id"])
    assert reader.proprio.shape[1] == reader.action.shape[1] == 22
