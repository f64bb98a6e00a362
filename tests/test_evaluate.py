"""Closed-loop evaluation (engine/policy/evaluate.py, flows/evaluate.py, ``egoengine
evaluate``): issue #21's Done-when — a tiny policy trained for a few steps on a store made
by the convert flow, evaluated for one trial in the robot world — and the errors of a model
that cannot drive the world.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from engine.cli import main
from engine.config import SynthConfig
from engine.episode import count_frames
from engine.policy import FlowMatchingPolicy, PolicyConfig, save_policy
from engine.policy.evaluate import (EvalError, evaluate_policy, policy_robot,
                                    wilson_interval)
from engine.policy.io import load_policy
from engine.policy.normalize import FeatureStats, NormStats
from engine.policy.train import train_policy
from engine.robots import XHAND, wrist_pose
from engine.sim.robot_world import RobotWorld
from engine.store.store import DatasetStore

pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry._logs module:DeprecationWarning")

#: the convert flow's test sizes (tests/test_flow_convert.py): object poses given
TINY = SynthConfig(width=96, height=72, preview=False, write_stereo=False,
                   write_object_poses=True)
TINY_POLICY = dict(image_size_px=[24, 32], visual_tokens=4, proprio_tokens=4,
                   context_tokens=2, hidden_dim=32, heads=2, mlp_ratio=2.0, encoder_layers=1,
                   decoder_layers=1, dropout=0.0, chunk_length=4, lr=3e-3, batch_size=4)


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def converted(convert_flow_store: Path) -> Path:
    """The session's store made by the convert flow (tests/conftest.py: mustard seeds 0, 1)."""
    return convert_flow_store


def test_the_world_starts_where_the_store_episode_does(converted: Path) -> None:
    """The robot world's sim frame and start pose agree with the pipeline's: the twin's
    alignment (solve artifact) and the store's first proprio row (the retargeted first
    frame of the noisy human tracks)."""
    from engine.artifacts import SolveArtifact

    store = DatasetStore(converted, read_only=True)
    ep = store.open_episode("mustard_seed0")
    with RobotWorld("mustard", 0, TINY, seconds=5.7) as w:
        solve_key = ep.provenance["stage_keys"]["solve"]
        sol = SolveArtifact.read(converted / "artifacts" / "solve" / solve_key)
        np.testing.assert_allclose(w.T_sim_world, sol.T_sim_world, atol=1e-9)
        q0 = np.asarray(ep.proprio[0], float)
        assert ep.proprio_names == w.proprio_names and ep.robot_type == w.robot_type
        p_store, R_store = wrist_pose(q0[:6])
        p, R = wrist_pose(w.start_q[:6])
        assert np.linalg.norm(p - p_store) < 0.03
        angle = np.arccos(np.clip((np.trace(R.T @ R_store) - 1) / 2, -1, 1))
        assert angle < 0.25, angle


def test_replaying_the_stored_actions_tracks_the_stored_proprio(converted: Path) -> None:
    """The "expert" use: the store episode's actions (the solved controls, sim frame)
    replayed in its own world from its first state; the wrist follows the store's proprio
    (the solver's rollout of the same controls in the twin's scene): same frame, same
    servo."""
    ep = DatasetStore(converted, read_only=True).open_episode("mustard_seed0")
    proprio, action = np.asarray(ep.proprio[...], float), np.asarray(ep.action[...], float)
    with RobotWorld("mustard", 0, TINY, seconds=5.7, start_q=proprio[0]) as w:
        r = w.replay(action[:-1])
    assert r.frames is not None and r.frames.shape == (ep.frames, 72, 96, 3)
    np.testing.assert_allclose(r.proprio[0], proprio[0], atol=1e-6)
    # wrist position gap per frame: sub-millimetre while both follow the same targets;
    # where the solve terminated early the store holds its last state, the world moves on
    gap = np.linalg.norm(r.proprio[:, :3] - proprio[:, :3], axis=1)
    assert np.median(gap) < 0.002 and np.mean(gap < 0.01) > 0.8, (np.median(gap), gap.max())
    assert isinstance(r.success["success"], bool)


def test_train_from_a_converted_store_then_evaluate_one_trial(converted: Path,
                                                              tmp_path: Path,
                                                              capsys: pytest.CaptureFixture
                                                              ) -> None:
    summary = train_policy(converted, tmp_path / "model", PolicyConfig(**TINY_POLICY),
                           steps=3, checkpoint_every=3, device="cpu", num_workers=0,
                           work=tmp_path / "work")
    model = Path(summary["out"])
    out = tmp_path / "eval"
    argv = ["evaluate", "--model", str(model), "--task", "mustard", "--trials", "1",
            "--out", str(out), "--device", "cpu", "--set", "synth.width=96",
            "--set", "synth.height=72", "--set", "synth.preview=false"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "[evaluate] trial 1/1 seed 2000" in cap.err and "mustard" in cap.out
    record = json.loads((out / "eval.json").read_text())
    assert (record["format"], record["version"], record["task"]) == \
        ("egoengine-eval", 1, "mustard")
    assert record["model"] == str(model.resolve()) and record["seeds"] == [2000]
    assert (record["robot"], record["side"]) == ("xhand", "right")
    [row] = record["trials"]
    n = RobotWorld("mustard", 2000, TINY).n_frames  # the human episode of seed 2000
    assert row["seed"] == 2000 and isinstance(row["success"], bool) and row["error"] is None
    assert (row["steps"], row["frames"]) == (n - 1, n)
    assert {"lifted_m", "final_dist_to_plate_m", "released"} <= set(row["details"]["criteria"])
    assert row["details"]["success"] == row["success"] and "rule" in row["details"]
    assert set(row["timings_s"]) == {"policy", "physics", "render"}
    sr = record["sr"]["mustard"]
    assert sr["trials"] == 1 and sr["successes"] == int(row["success"])
    assert sr["ci95"] == list(wilson_interval(sr["successes"], 1))
    cfg = record["config"]
    assert cfg["synth"]["width"] == 96 and cfg["chunk_length"] == 4
    assert cfg["n_action_steps"] == 4 and cfg["image_size_px"] == [24, 32]
    assert record["code_version"] and record["device"] == "cpu"
    # the grid: a decodable video with one frame per frame of the trial
    assert count_frames(out / "grid.mp4") == n == record["grid_frames"]
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] == 6 * 320  # 6 frames, tiles 320 px wide
    assert count_frames(out / "trials" / "seed-2000.mp4") == n


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(0, 1)
    assert lo == 0.0 and hi == pytest.approx(0.7935, abs=1e-4)
    lo, hi = wilson_interval(8, 10)
    assert (lo, hi) == (pytest.approx(0.4902, abs=1e-4), pytest.approx(0.9433, abs=1e-4))
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def _model(folder: Path, robot_type: str, names: list[str]) -> Path:
    def feat(prefix: str) -> FeatureStats:
        cols = [prefix + n for n in names]
        return FeatureStats(cols, [0.0] * len(cols), [1.0] * len(cols), [-1.0] * len(cols),
                            [1.0] * len(cols))
    stats = NormStats(robot_type, feat(""), feat("act:"), 10, ["e0"])
    save_policy(FlowMatchingPolicy(PolicyConfig(**TINY_POLICY), stats), folder)
    return folder


def test_a_model_of_another_robot_is_one_clear_error(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    other = _model(tmp_path / "other-hand", "test_hand", ["q0", "q1"])
    with pytest.raises(EvalError, match=f"{other}: the policy was trained for robot_type "
                       "'test_hand', which no registered robot is"):
        evaluate_policy(other, "mustard", 1, out_dir=tmp_path / "out")
    assert not (tmp_path / "out").exists()  # refused before any trial
    argv = ["evaluate", "--model", str(other), "--task", "mustard", "--trials", "1",
            "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(other) in err[0] and "test_hand" in err[0]
    # the XHand's robot type, but columns of neither side (names without the prefix)
    renamed = _model(tmp_path / "renamed", XHAND.robot_type,
                     [n.removeprefix("right_") for n in XHAND.proprio_names("right")])
    with pytest.raises(EvalError, match=f"{renamed}: the policy's proprio / action columns"):
        policy_robot(load_policy(renamed).stats, str(renamed))
    assert main(["evaluate", "--model", str(tmp_path / "missing"), "--task", "mustard"]) == 2
    assert "not a loadable policy folder" in capsys.readouterr().err
