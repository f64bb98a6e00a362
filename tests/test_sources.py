"""The ablation's training sets (engine/policy/sources.py) from converted episodes: each
source's frames (human = the episode video as decoded, robot = render's lossless frames,
bit for bit, expert = the solved controls replayed and rendered in the episode's own
synthetic world) and actions (retargeted = the solver's reference, solved = commit's), the
same names everywhere, ``full`` identical to the committed episode, re-builds skipped, clear
errors; and the downstream benchmark's smoke run and statistics (benchmarks/downstream.py).

Two tiny synthetic mustard episodes are converted once per session by the convert flow
(``convert_flow_store`` in tests/conftest.py: Replay, OpenCV inpainting, no previews)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from engine.artifacts import RenderArtifact, RetargetArtifact, SolveArtifact, TwinArtifact
from engine.config import SynthConfig
from engine.episode import read_episode
from engine.policy.evaluate import wilson_interval
from engine.policy.sources import (SOURCES, EpisodeArtifacts, SourceError, build_source_store,
                                   build_source_stores, converted_episodes)
from engine.sim.scene import transform_q
from engine.store.store import DatasetStore
from engine.visual.robot import finite_steps


@pytest.fixture(scope="module")
def converted(convert_flow_store: Path) -> Path:
    """The session's store (= work folder) made by the convert flow from two tiny mustard
    episodes (tests/conftest.py: seeds 0, 1; Replay, OpenCV inpainting)."""
    return convert_flow_store


@pytest.fixture(scope="module")
def built(converted: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("sources")
    summary = build_source_stores(converted, out)
    assert set(summary) == {"human", "visual", "action", "full", "expert"}
    return {name: Path(s["store"]) for name, s in summary.items()}


def test_each_source_has_its_frames_actions_and_the_same_names(converted: Path,
                                                               built: dict[str, Path]) -> None:
    committed = DatasetStore(converted, read_only=True)
    ids = [e.id for e in committed.episodes()]
    assert ids == ["mustard_seed0", "mustard_seed1"]
    for eid in ids:
        art = EpisodeArtifacts.from_store(converted, eid)
        ref = committed.open_episode(eid)
        human = np.stack(list(read_episode(art.episode_dir, validate=False).rgb_frames()))
        ren = RenderArtifact.read(art.stage_dir("render"))
        ret = RetargetArtifact.read(art.stage_dir("retarget"))
        twin = TwinArtifact.read(art.stage_dir("twin"), hand_masks=False)
        sol = SolveArtifact.read(art.stage_dir("solve"))
        q_ref = ret.hands[sol.summary.get("side", "right")].q_ref
        q = transform_q(q_ref, twin.T_sim_world).astype(np.float32)
        assert ren.frames is not None and not np.array_equal(ren.frames, human)
        for name, path in built.items():
            if name == "expert":  # its own test below
                continue
            got = DatasetStore(path, read_only=True).open_episode(eid)
            frames, actions = {"human": ("human", "retarget"), "visual": ("robot", "retarget"),
                               "action": ("human", "solve"),
                               "full": ("robot", "solve")}[name]
            assert got.provenance["training_set"]["name"] == name
            assert got.provenance["from"]["attempt"] == ref.attempt
            assert (got.robot_type, got.proprio_names, got.action_names) == \
                (ref.robot_type, ref.proprio_names, ref.action_names), name
            assert (got.task, got.source, got.fps, got.frames, got.metrics) == \
                (ref.task, ref.source, ref.fps, ref.frames, ref.metrics), name
            rgb = got.rgb[...]
            if frames == "human":  # the episode video, decoded as every stage decodes it
                assert np.array_equal(rgb, human), name
                assert got.robot_visible_mask is None
            else:  # render's lossless frames and mask, bit for bit
                assert np.array_equal(rgb, ren.frames), name
                assert np.array_equal(got.robot_visible_mask[...], ren.robot_mask), name
            proprio, action = got.proprio[...], got.action[...]
            if actions == "solve":
                assert np.array_equal(proprio, ref.proprio[...]), name
                assert np.array_equal(action, ref.action[...]), name
                assert np.array_equal(got.object_poses[...], ref.object_poses[...]), name
            else:  # the reference pose is the state, its next pose the (Replay) command
                assert np.array_equal(proprio, q), name
                assert np.array_equal(action[:-1], q[1:]) and np.array_equal(action[-1], q[-1])
                poses = np.stack([twin.object_poses[k] for k in sorted(twin.object_poses)], 1)
                assert np.array_equal(got.object_poses[...], poses), name
        # a Replay solve executes the reference: its commands are the retargeted ones
        # (up to its termination, after which commit holds the last one)
        n = finite_steps(sol.ctrl)
        assert sol.summary["mode"] == "replay" and n > 10
        solved = DatasetStore(built["full"]).open_episode(eid).action[...]
        retargeted = DatasetStore(built["human"]).open_episode(eid).action[...]
        assert np.array_equal(solved[:n], retargeted[:n])


def test_expert_is_the_solved_controls_replayed_in_the_episodes_own_world(
        converted: Path, built: dict[str, Path]) -> None:
    """The expert source: the synthetic world of the episode's (task, seed, synth config)
    with the robot in it, the solved controls replayed there and rendered by the simulator;
    frames = the episode's count, the solved actions, the replay's own proprio, the same
    names; the replay agrees with the solve (recorded in the provenance)."""
    from engine.sim.robot_world import RobotWorld
    from engine.visual.robot import finite_steps

    committed = DatasetStore(converted, read_only=True)
    expert = DatasetStore(built["expert"], read_only=True)
    for info in committed.episodes():
        ref, got = committed.open_episode(info.id), expert.open_episode(info.id)
        art = EpisodeArtifacts.from_store(converted, info.id)
        assert (got.robot_type, got.proprio_names, got.action_names, got.object_names) == \
            (ref.robot_type, ref.proprio_names, ref.action_names, ref.object_names)
        assert (got.task, got.source, got.fps, got.frames, got.metrics) == \
            (ref.task, ref.source, ref.fps, ref.frames, ref.metrics)
        rgb = got.rgb[...]
        assert rgb.shape == (ref.frames, 72, 96, 3) and got.robot_visible_mask is None
        human = np.stack(list(read_episode(art.episode_dir, validate=False).rgb_frames()))
        assert not np.array_equal(rgb[0], human[0])  # the robot, not the human
        assert not np.array_equal(rgb, ref.rgb[...])  # rendered, not render's blend
        # actions: the solved commands as commit stores them; proprio: the replay's joints,
        # from the solved trajectory's first state, tracking the solver's rollout
        assert np.array_equal(got.action[...], ref.action[...])
        proprio, solved = got.proprio[...], ref.proprio[...]
        assert np.array_equal(proprio[0], solved[0]) and not np.array_equal(proprio, solved)
        sol = SolveArtifact.read(art.stage_dir("solve"))
        n = min(finite_steps(sol.ctrl) + 1, ref.frames)
        gap = np.linalg.norm(proprio[:n, :3] - solved[:n, :3], axis=1)
        assert np.median(gap) < 0.002, np.median(gap)
        # the same world the episode was made in: its first rendered frame is the world's
        # (task, seed, synth config) with the robot at the solved start state
        extra = read_episode(art.episode_dir, validate=False).meta.extra
        with RobotWorld("mustard", extra["seed"], SynthConfig(**extra["synth_config"]),
                        T_sim_world=sol.T_sim_world, start_q=solved[0].astype(float),
                        seconds=extra["seconds"]) as w:
            assert w.n_frames == ref.frames
            assert np.array_equal(w.render(), rgb[0])
        prov = got.provenance["training_set"]
        assert prov["name"] == "expert"
        agree = prov["agreement"]
        print(info.id, json.dumps(agree))
        assert agree["solve_success"] == bool(ref.metrics["sr"])
        assert agree["success_agrees"] == (agree["solve_success"] == agree["replay_success"])
        assert agree["frames_compared"] == n
        errors = agree["object_position_error_m"]
        assert set(errors) == set(ref.object_names)
        # the plate is never touched; the bottle follows the solve's for most of the way
        assert errors["plate"]["max"] < 0.01, errors
        assert errors["mustard"]["median"] < 0.05, errors
        poses = got.object_poses[...]
        assert np.abs(poses[0, :, :3, 3] - ref.object_poses[0, :, :3, 3]).max() < 0.01


def test_expert_needs_the_synthetic_world(converted: Path, tmp_path: Path) -> None:
    art = EpisodeArtifacts.from_store(converted, "mustard_seed0")
    folder = tmp_path / "mustard_seed0"
    shutil.copytree(art.episode_dir, folder)
    meta = json.loads((folder / "episode.json").read_text())
    meta["extra"].pop("seed")
    (folder / "episode.json").write_text(json.dumps(meta))
    with pytest.raises(SourceError, match=r"episode mustard_seed0: .*episode\.json is not a "
                                          r"synthetic episode .*missing seed"):
        SOURCES["expert"].build(dataclasses.replace(art, episode_dir=folder))
    meta["extra"]["seed"] = 1  # another seed: another world
    (folder / "episode.json").write_text(json.dumps(meta))
    with pytest.raises(SourceError, match=r"episode mustard_seed0: the rebuilt world's camera "
                                          "trajectory differs"):
        SOURCES["expert"].build(dataclasses.replace(art, episode_dir=folder))


def test_full_is_the_committed_episode_bit_for_bit(converted: Path,
                                                   built: dict[str, Path]) -> None:
    committed = DatasetStore(converted, read_only=True)
    full = DatasetStore(built["full"], read_only=True)
    for info in committed.episodes():
        a, b = committed.open_episode(info.id), full.open_episode(info.id)
        for array in ("rgb", "proprio", "action", "object_poses", "robot_visible_mask"):
            x, y = getattr(a, array), getattr(b, array)
            assert x.dtype == y.dtype and x.shape == y.shape, array
            assert np.array_equal(x[...], y[...]), array
        assert a.object_names == b.object_names
        drop = ("attempt", "created_at", "created_unix", "completed_at", "writer",
                "provenance")
        assert {k: v for k, v in a.attrs.items() if k not in drop} == \
            {k: v for k, v in b.attrs.items() if k not in drop}


def test_a_rebuild_keeps_what_is_up_to_date(converted: Path, built: dict[str, Path]) -> None:
    episodes = converted_episodes(converted)
    again = build_source_store("visual", episodes, built["visual"])
    assert again["written"] == [] and again["skipped"] == ["mustard_seed0", "mustard_seed1"]
    attempt = DatasetStore(built["visual"]).open_episode("mustard_seed0").attempt
    # another committed attempt of the episode (a re-conversion) is written again
    other = [dataclasses.replace(episodes[0], attempt="0" * 32)]
    assert build_source_store("visual", other, built["visual"])["written"] == ["mustard_seed0"]
    assert DatasetStore(built["visual"]).open_episode("mustard_seed0").attempt != attempt


def test_a_missing_artifact_names_the_episode_and_the_file(converted: Path,
                                                           tmp_path: Path) -> None:
    work = tmp_path / "work"
    shutil.copytree(converted, work)
    art = EpisodeArtifacts.from_store(work, "mustard_seed1")
    (art.stage_dir("render") / RenderArtifact.FRAMES).unlink()
    with pytest.raises(SourceError, match=r"episode mustard_seed1: .*observation\.npz: "
                                          r"missing"):
        build_source_store("visual", [art], tmp_path / "visual")
    assert build_source_store("human", [art], tmp_path / "human")["written"] == [
        "mustard_seed1"]  # the human source reads no render frames
    (art.stage_dir("retarget") / RetargetArtifact.NPZ).unlink()
    with pytest.raises(SourceError, match=r"episode mustard_seed1: .*retarget\.npz: missing"):
        SOURCES["human"].build(art)
    shutil.rmtree(art.stage_dir("solve"))
    with pytest.raises(SourceError, match=r"episode mustard_seed1: the solve artifact .* is "
                                          "missing"):
        SOURCES["action"].build(art)
    with pytest.raises(SourceError, match="unknown source"):
        build_source_stores(work, tmp_path / "x", ["human", "teleop"])


def test_gap_intervals_are_newcombes() -> None:
    """The benchmark's interval of a difference of two SRs: Newcombe (1998) method 10,
    his worked examples 56/70 - 48/80 = 0.2, 95 % [0.0524, 0.3339] and 9/10 - 3/10 = 0.6,
    [0.1705, 0.8090] (Newcombe 1998, Table II); an SR's is Wilson's."""
    from benchmarks.downstream import gap_interval, gaps

    lo, hi = gap_interval(56, 70, 48, 80)
    assert (round(lo, 4), round(hi, 4)) == (0.0524, 0.3339)
    lo, hi = gap_interval(9, 10, 3, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.1705, 0.8090)
    lo, hi = gap_interval(0, 10, 0, 10)
    assert lo < 0 < hi and abs(lo + hi) < 1e-12
    rows = [dict(source=s, task="mustard", demos=5, successes=k, trials=20, sr=k / 20)
            for s, k in (("full", 12), ("expert", 15), ("human", 0))]
    got = gaps(rows)
    assert [(g["a"], g["b"]) for g in got] == [("full", "expert"), ("full", "human"),
                                               ("expert", "human")]
    assert got[0]["gap"] == -0.15 and got[0]["ci95"][0] < -0.15 < got[0]["ci95"][1] < 0.2
    assert got[2]["ci95"][0] > 0  # 15/20 vs 0/20: a gap the interval is sure of


@pytest.fixture
def one_thread() -> Iterator[None]:
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
def test_downstream_smoke_run(converted: Path, tmp_path: Path, one_thread: None) -> None:
    """The benchmark on the converted store: two sources, one task, two episodes, two
    training steps of the test-size policy; the closed-loop evaluation runs (one trial)
    once engine.policy.evaluate exists, else the benchmark stops after training (exit 2)."""
    from benchmarks.downstream import EXIT_NO_EVALUATION, main

    out = tmp_path / "downstream.json"
    code = main(["--store", str(converted), "--root", str(tmp_path / "ds"), "--tasks",
                 "mustard", "--sources", "human,full", "--steps", "2", "--tiny",
                 "--workers", "0", "--device", "cpu", "--trials", "1", "--json", str(out)])
    r = json.loads(out.read_text())
    evaluator = importlib.util.find_spec("engine.policy.evaluate") is not None
    assert code == (0 if evaluator else EXIT_NO_EVALUATION)
    if evaluator:  # eval.json parsed: one row per (source, task, demos), Wilson intervals
        assert [(x["source"], x["task"], x["demos"], x["trials"]) for x in r["results"]] \
            == [("human", "mustard", 2, 1), ("full", "mustard", 2, 1)]
        for x in r["results"]:
            assert x["ci95"] == [round(v, 4) for v in wilson_interval(x["successes"], 1)]
        (g,) = r["gaps"]
        assert (g["a"], g["b"]) == ("human", "full") and -1 <= g["ci95"][0] <= g["gap"]
    assert set(r["sr"]) == {"human", "full"} and set(r["sr"]["full"]) == {"mustard"}
    assert r["demos_per_task"] == {"mustard": 2} and r["trials"] == 1
    assert r["train_episodes"] == {"mustard": ["mustard_seed0", "mustard_seed1"]}
    for run in r["runs"]:
        assert run["train"]["steps"] == 2 and run["episodes"] == ["mustard_seed0",
                                                                  "mustard_seed1"]
        assert (Path(run["model"]) / "model.safetensors").is_file()
        sr = r["sr"][run["source"]]["mustard"]
        assert (0.0 <= sr <= 1.0) if evaluator else sr is None
