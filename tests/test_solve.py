"""engine.solve end to end on a synthetic episode: twin → retarget → replay / MPC, the
artifacts of ``egoengine solve``, the cost accounting, bad input; MJX vs CPU backends."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from engine.artifacts import SolveArtifact, TwinArtifact
from engine.cli import main
from engine.config import SynthConfig, load_config
from engine.errors import ArtifactError
from engine.sim import CPURollout, load_problem
from engine.solve import solve
from engine.solve.cli_entry import run_solve
from engine.solve.replay import plan_replay
from engine.synth.generate import synthesize

STEPS = 40  # two chunks of H = 20


class Case(NamedTuple):
    ep: Path
    work: Path  # the stage artifacts, the flow's layout
    twin: Path
    retarget: Path


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Case:
    """A mustard episode with given object poses, its twin and its retarget artifacts (made
    through the stage commands' own path, so that ``egoengine solve`` finds them cached)."""
    from engine.cli.stages import run_upto
    from engine.store.artifacts import ArtifactStore

    root = tmp_path_factory.mktemp("solve")
    ep = root / "mustard"
    synthesize("mustard", 0, ep, SynthConfig(width=160, height=120, preview=False,
                                             write_stereo=False, write_object_poses=True))
    work = root / "work"
    ret = run_upto("retarget", ep, load_config(None, []), work)[0]
    twin = ArtifactStore(work).lookup("twin", ret["inputs"]["twin"])
    assert twin is not None
    return Case(ep, work, ArtifactStore(work).dir_of(twin), ArtifactStore(work).dir_of(ret))


def _cfg(*extra: str):
    return load_config(None, ["solve.mpc.samples=8", "solve.mpc.iterations=2",
                              "solve.threads=2", "solve.preview=false", *extra])


def _mustard(case, cfg, steps: int = STEPS):
    """The fixture's mustard problem, cut to its first ``steps`` control steps."""
    return load_problem(case.ep, case.twin, case.retarget, cfg, max_steps=steps)


def test_problem_from_artifacts(case) -> None:
    pb = _mustard(case, _cfg())
    assert pb.reference.steps == STEPS + 1
    assert pb.scene.tracked == ["mustard"]  # the plate does not move: welded, not tracked
    assert pb.scene.info["objects"]["plate"]["joint"] == "fixed"
    # the reference starts where the simulated object starts (sim frame)
    be = CPURollout(pb.scene, threads=1)
    tr = be.rollout(pb.scene.initial_state(), pb.reference.ctrl[None, 1:2])
    assert np.linalg.norm(tr.obj_pos[0, 0, 0] - pb.reference.obj_pos[0, 0]) < 0.005
    be.close()


def test_replay_and_mpc_metrics_and_cost(case) -> None:
    cfg = _cfg()
    pb = _mustard(case, cfg)
    be = CPURollout(pb.scene, threads=2)
    rep = solve(pb, be, cfg.solve, mode="replay")
    assert rep.metrics.steps == STEPS and rep.metrics.sim_steps == STEPS
    assert 0 < rep.metrics.tau <= STEPS
    n0 = be.steps_simulated
    mpc = solve(pb, be, cfg.solve, mode="mpc")
    # every sample of every iteration counts: samples × window steps per iteration
    spent = sum(8 * c["window"] * c["iterations"] for c in mpc.chunks)
    assert mpc.metrics.sim_steps == spent == be.steps_simulated - n0
    assert [c["start"] for c in mpc.chunks][:2] == [0, 20][:len(mpc.chunks)]
    assert mpc.chunks[0]["window"] == 40
    d = mpc.metrics.as_dict()
    assert set(d) >= {"sr", "step", "reward", "cost", "sim_steps"}
    assert np.all(np.isfinite(mpc.e[:mpc.metrics.tau]))
    be.close()


def test_solve_cli_writes_artifacts(case, capsys) -> None:
    """``egoengine solve`` runs through run_stage into the work folder: the upstream stages
    are cached, the solve artifact is read back through SolveArtifact (with its scene)."""
    rc = main(["solve", str(case.ep), "--work", str(case.work), "--mode", "replay",
               "solve.preview_width=160"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    for line in ("ingest: cached", "twin: cached", "retarget: cached", "solve: ran in"):
        assert f"egoengine solve: {line}" in err, err
    printed = json.loads(out)
    art = SolveArtifact.read(printed["dir"], scene=True)
    assert printed["stage"] == "solve" and not printed["cached"]
    s = art.summary
    assert s["mode"] == "replay" and s["steps"] > 100 and s["sim_steps"] == s["steps"]
    assert printed["summary"]["tau"] == s["tau"]
    T = s["steps"]
    assert art.wrist_pos_m.shape == (T, 3) and art.finger_q_rad.shape == (T, 12)
    assert art.object_pos_m.shape == (T, 1, 3) and art.valid_steps == s["tau"]
    assert art.object_names == ["mustard"] and art.robot == "xhand"
    assert art.scene is not None and art.scene.model.nq == art.qpos.shape[1]
    assert (Path(printed["dir"]) / SolveArtifact.PREVIEW).stat().st_size > 10_000
    # the same command again: every stage cached, nothing written
    assert main(["solve", str(case.ep), "--work", str(case.work), "--mode", "replay",
                 "solve.preview_width=160"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["cached"] and "solve: cached" in err


def test_solve_bad_input_is_one_clear_error(case, tmp_path, capsys) -> None:
    rc = main(["solve", str(tmp_path / "nope"), "--work", str(tmp_path / "w")])
    err = capsys.readouterr().err
    assert rc == 2 and "nope is not a folder" in err and err.count("\n") == 1
    with pytest.raises(ArtifactError, match=r"nope/twin.npz: missing .*egoengine twin"):
        run_solve(case.ep, tmp_path / "nope", case.retarget, tmp_path / "o1")
    broken = tmp_path / "twin"
    broken.mkdir()
    (broken / TwinArtifact.NPZ).write_bytes(b"not a zip")
    with pytest.raises(ArtifactError, match="unreadable twin artifact"):
        run_solve(case.ep, broken, case.retarget, tmp_path / "o2")


@pytest.mark.skipif(os.environ.get("EGOENGINE_SKIP_MJX") == "1", reason="EGOENGINE_SKIP_MJX=1")
def test_mjx_backend_matches_cpu() -> None:
    """Same scene, same initial state, same controls: MJX (on the CPU here) and
    ``mujoco.rollout`` agree on the robot joints, the object pose and the contact flags."""
    from engine.config import SimConfig
    from engine.sim import MJXRollout, build_scene
    from tests.test_sim import FPS, TABLE_Z, cube_object, q_above

    cube = cube_object()
    cube.tracked = True
    sc = build_scene([cube], TABLE_Z, q_above(height=0.10), FPS,
                     SimConfig(substeps=4, robot_self_collision=False, collision="box",
                               contacts="solver"))  # the MJX preset's contact set
    q = sc.qpos0[:18].copy()
    T = 12
    u = np.repeat(q[None, None], 2, 0).repeat(T, 1)
    u[:, :, 0] = 0.6 - 0.13
    u[:, :, 2] = np.linspace(q[2], TABLE_Z + 0.05 + 0.0105 - 0.003, T)  # press onto the cube
    u[1, :, 1] += 0.01
    s0 = sc.initial_state()
    a = CPURollout(sc, threads=1).rollout(s0, u)
    b = MJXRollout(sc).rollout(s0, u)
    assert np.abs(a.qpos[..., :18] - b.qpos[..., :18]).max() < 2e-3  # m / rad (float32)
    assert np.abs(a.obj_pos - b.obj_pos).max() < 2e-3
    # the constraint warm start after every control step (what a continuation starts with)
    assert b.warmstart.shape == (2, T, sc.model.nv) and np.isfinite(b.warmstart).all()
    assert a.other_contact.any() and b.other_contact.any()  # the fingers reach the cube
    assert (a.other_contact == b.other_contact).mean() >= 0.9


def _has_warp() -> bool:
    import importlib.util
    return importlib.util.find_spec("warp") is not None


@pytest.mark.skipif(not _has_warp(), reason="warp-lang not installed (pip install .[gpu])")
def test_warp_backend_matches_cpu() -> None:
    """MJX's Warp implementation (GPU workers; Warp's CPU device where there is none) and
    ``mujoco.rollout`` agree on the same press-onto-the-cube rollouts as the MJX test."""
    from engine.config import SimConfig
    from engine.sim import build_scene
    from engine.sim.rollout import MJXWarpRollout
    from tests.test_sim import FPS, TABLE_Z, cube_object, q_above

    cube = cube_object()
    cube.tracked = True
    sc = build_scene([cube], TABLE_Z, q_above(height=0.10), FPS,
                     SimConfig(substeps=4, robot_self_collision=False, collision="box",
                               contacts="solver"))
    q = sc.qpos0[:18].copy()
    T = 12
    u = np.repeat(q[None, None], 2, 0).repeat(T, 1)
    u[:, :, 0] = 0.6 - 0.13
    u[:, :, 2] = np.linspace(q[2], TABLE_Z + 0.05 + 0.0105 - 0.003, T)
    u[1, :, 1] += 0.01
    s0 = sc.initial_state()
    a = CPURollout(sc, threads=1).rollout(s0, u)
    b = MJXWarpRollout(sc).rollout(s0, u)
    assert np.abs(a.qpos[..., :18] - b.qpos[..., :18]).max() < 2e-3
    assert np.abs(a.obj_pos - b.obj_pos).max() < 2e-3
    assert b.warmstart.shape == (2, T, sc.model.nv) and np.isfinite(b.warmstart).all()
    assert a.other_contact.any() and b.other_contact.any()
    assert (a.other_contact == b.other_contact).mean() >= 0.9


def test_auto_backend_picks_cpu_without_a_gpu(caplog) -> None:
    """solve.backend=auto on a machine whose JAX sees no GPU: the CPU backend, and it
    says so."""
    import logging

    from engine.config import SimConfig
    from engine.sim import build_scene, make_backend
    from engine.sim.rollout import gpu_available
    from tests.test_sim import FPS, TABLE_Z, cube_object, q_above

    if gpu_available():
        pytest.skip("this machine has a GPU")
    cube = cube_object()
    cube.tracked = True
    sc = build_scene([cube], TABLE_Z, q_above(height=0.10), FPS, SimConfig(substeps=4))
    with caplog.at_level(logging.INFO, logger="egoengine.sim"):
        be = make_backend(sc, "auto", threads=1)
    assert be.name == "cpu" and "auto -> cpu" in caplog.text
    be.close()


def test_auto_keeps_small_solver_batches_on_the_cpu() -> None:
    """auto on a GPU machine: the solver's default batches (32 MPC samples, 64 RL envs) stay
    on the CPU, where the host's cores are faster (benchmarks.md); wide ones go to the GPU."""
    from engine.config import SolveConfig
    from engine.sim.rollout import choose_auto
    from engine.solve import rollout_batch

    cfg = SolveConfig()
    assert rollout_batch(cfg, "mpc") == 32 and rollout_batch(cfg, "rl") == 64
    assert rollout_batch(cfg, "adaptive") == 64 and rollout_batch(cfg, "replay") == 1
    wide = SolveConfig.model_validate({"mpc": {"samples": 512},
                                       "domain_randomization": {"rollouts": 4}})
    assert rollout_batch(wide, "mpc") == 2048 and rollout_batch(wide, "adaptive") == 2048
    name, why = choose_auto(gpu=True, warp=True, batch=rollout_batch(cfg, "adaptive"),
                            gpu_min_batch=cfg.gpu_min_batch)
    assert name == "cpu" and "batch 64 is below solve.gpu_min_batch=1024" in why
    assert choose_auto(True, True, rollout_batch(wide, "mpc"))[0] == "warp"
    assert choose_auto(True, False, 4096)[0] == "mjx"
    assert choose_auto(True, True, None)[0] == "warp"  # batch unknown: the GPU
    assert choose_auto(False, True, 65536)[0] == "cpu"  # no GPU: always the CPU
    assert choose_auto(True, True, 64, gpu_min_batch=1)[0] == "warp"


def test_real_transfer_preset_scores_randomised_copies(case) -> None:
    """solve_real.yaml: every sample is rolled out on 8 randomised copies (all counted)."""
    from pathlib import Path
    cfg = load_config(Path(__file__).parents[1] / "configs" / "solve_real.yaml",
                      ["solve.mpc.samples=4", "solve.mpc.iterations=1", "solve.threads=2"])
    pb = _mustard(case, cfg, 20)
    from engine.sim import make_variants
    dr = cfg.solve.domain_randomization
    be = CPURollout(pb.scene, 2, make_variants(pb.scene, 8, dr.mass_scale, dr.pair_margin_m))
    res = solve(pb, be, cfg.solve, mode="mpc")
    assert res.metrics.sim_steps == 4 * 8 * 20
    assert len(res.chunks) == 1 and res.chunks[0]["window"] == 20
    be.close()


RL_SMALL = ("solve.rl.envs=8", "solve.rl.iterations=2", "solve.rl.minibatches=2",
            "solve.rl.epochs=2", "solve.rl.hidden=[16,16]")


def test_rl_and_adaptive_modes_count_every_step(case) -> None:
    cfg = _cfg(*RL_SMALL)
    pb = _mustard(case, cfg)
    be = CPURollout(pb.scene, threads=2)
    for mode in ("rl", "adaptive"):
        n0 = be.steps_simulated
        res = solve(pb, be, cfg.solve, mode=mode)
        assert res.mode == mode and res.chunks
        assert res.metrics.sim_steps == be.steps_simulated - n0
        assert res.metrics.sim_steps == sum(sum(c["sim_steps"].values()) for c in res.chunks)
        for c in res.chunks:
            ladder = ["rl"] if mode == "rl" else ["replay", "mpc", "rl"]
            i = ladder.index(c["tried"][0])  # > 0 only for a chunk redone by backtracking
            assert c["tried"] == ladder[i:i + len(c["tried"])] and c["mode"] in c["tried"]
            assert i == 0 or c.get("backtracked")
            # a cheaper mode that made the window feasible stops the ladder there
            assert c["tried"][-1] == c["mode"] or not c["feasible"]
            # planning seconds per mode tried, next to its simulator steps
            assert list(c["wall_s"]) == c["tried"] and min(c["wall_s"].values()) >= 0
        assert sum(sum(c["wall_s"].values()) for c in res.chunks) <= res.wall_s
        if mode == "rl":
            # envs × window steps per iteration + the mean policy's rollout
            c = res.chunks[0]
            assert c["sim_steps"]["rl"] == c["window"] * (8 * c["iterations"] + 1)
    be.close()


def test_rl_action_repeat_holds_the_residual(case) -> None:
    """solve.rl.action_repeat=k: the policy's residual (executed control − reference) is
    held for k control steps; every simulated step is still counted."""
    k = 5
    cfg = _cfg(*RL_SMALL, f"solve.rl.action_repeat={k}", "solve.rl.early_stop=false")
    pb = _mustard(case, cfg, 20)
    be = CPURollout(pb.scene, threads=2)
    res = solve(pb, be, cfg.solve, mode="rl")
    c = res.chunks[0]
    assert c["sim_steps"]["rl"] == c["window"] * (8 * c["iterations"] + 1) == res.metrics.sim_steps
    sc = pb.scene
    free = ~np.isclose(res.ctrl, sc.ctrl_low) & ~np.isclose(res.ctrl, sc.ctrl_high)
    resid = res.ctrl - pb.reference.ctrl[1:21]  # the first window's nominal: the reference
    blocks = resid[:20].reshape(20 // k, k, -1)
    held = np.abs(blocks - blocks[:, :1]).max(axis=1)
    assert np.all(held[free[:20].reshape(20 // k, k, -1).all(axis=1)] < 1e-9)
    assert np.abs(resid[:20]).max() > 1e-6  # the residual is not zero
    be.close()


def test_killed_solve_resumes_at_its_last_chunk(tmp_path) -> None:
    """A real ``egoengine solve --mode adaptive`` killed with SIGKILL after a committed
    chunk resumes there (its checkpoint lives in the work folder under the solve key) and,
    seeded, ends with the same result as an uninterrupted run."""
    import shutil
    import signal
    import subprocess
    import sys
    import time

    from engine.cli.stages import run_upto
    from engine.solve.checkpoint import FILE

    ep = tmp_path / "ep"
    synthesize("mustard", 0, ep, SynthConfig(width=96, height=72, preview=False,
                                             write_stereo=False, write_object_poses=True),
               seconds=5.7)
    ov = ["solve.mpc.samples=8", "solve.mpc.iterations=2", "solve.threads=1",
          "solve.preview=false", "retarget.overlay_video=false", *RL_SMALL]
    ref_work, work = tmp_path / "uninterrupted", tmp_path / "killed"
    run_upto("retarget", ep, load_config(None, ov), ref_work)
    shutil.copytree(ref_work, work)  # the same cached twin and retarget in both
    repo = Path(__file__).resolve().parents[1]

    def cmd(w):
        return [sys.executable, "-m", "engine.cli", "solve", str(ep), "--mode", "adaptive",
                "--work", str(w), *ov]

    def solved(w) -> SolveArtifact:
        r = subprocess.run(cmd(w), cwd=repo, check=True, capture_output=True, timeout=600,
                           text=True)
        return SolveArtifact.read(json.loads(r.stdout)["dir"])

    # the uninterrupted run goes on beside the one that is killed (one thread each)
    with open(tmp_path / "uninterrupted.err", "w") as err:
        ref = subprocess.Popen(cmd(ref_work), cwd=repo, stdout=subprocess.PIPE, stderr=err,
                               text=True)
    proc = subprocess.Popen(cmd(work), cwd=repo, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    solve_dir = work / "artifacts" / "solve"
    deadline = time.monotonic() + 300
    try:
        try:
            while not list(solve_dir.glob(f".work-*/{FILE}")):
                assert proc.poll() is None, "the solve ended before its first checkpoint"
                assert time.monotonic() < deadline
                time.sleep(0.02)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        assert not [d for d in solve_dir.iterdir() if not d.name.startswith(".")]
        out, _ = ref.communicate(timeout=600)
    finally:
        if ref.poll() is None:  # something above failed: do not leave it running
            ref.kill()
            ref.wait()
    assert ref.returncode == 0, (tmp_path / "uninterrupted.err").read_text()[-2000:]
    a = SolveArtifact.read(json.loads(out)["dir"])
    b = solved(work)
    sa, sb = a.summary, b.summary
    assert sa["resumed_at"] is None and sb["resumed_at"] and sb["resumed_at"] >= 20
    assert not list(solve_dir.glob(".work-*"))  # removed once the result is written
    for k in ("tau", "reward", "sim_steps", "chunk_modes"):
        assert sa[k] == sb[k], k
    np.testing.assert_array_equal(a.ctrl, b.ctrl)
    np.testing.assert_array_equal(a.object_pos_m, b.object_pos_m)


def _use_planners(monkeypatch, fns: dict) -> None:
    """Replace the registered planners of these modes (for this test only) by functions
    ``fn(ctx, win) -> WindowPlan``; their places in the adaptive ladder stay."""
    from engine.solve import types as T

    for name, fn in fns.items():
        assert name in T.PLANNERS
        monkeypatch.setitem(T.PLANNERS, name, T.FunctionPlanner(name, fn))


def test_adaptive_backtracks_one_chunk_up_the_ladder(case, monkeypatch) -> None:
    """A chunk no mode can make feasible after a Replay commit sends the search back: the
    previous chunk is redone from its start with MPC, then the failing chunk passes. The
    planners are the real Replay rollout with the feasibility of the scenario imposed."""
    from engine.solve import solver as S

    cfg = _cfg()
    pb = _mustard(case, cfg)
    be = CPURollout(pb.scene, threads=1)
    calls, committed_first = [], {}

    def fake(mode):
        def plan(ctx, win):
            p = plan_replay(ctx, win)
            calls.append((mode, win.k0))
            if win.k0 == 0:
                ok = True
                committed_first["mode"] = mode  # the loop commits the first feasible plan
            else:  # the second chunk is reachable only from an MPC first chunk
                ok = committed_first["mode"] == "mpc" and mode == "replay"
            p.mode, p.feasible, p.tau = mode, ok, (win.w if ok else 5)
            return p
        return plan
    _use_planners(monkeypatch, {m: fake(m) for m in ("replay", "mpc", "rl")})
    n0 = be.steps_simulated
    res = S.solve(pb, be, cfg.solve, mode="adaptive")
    assert calls == [("replay", 0), ("replay", 20), ("mpc", 20), ("rl", 20), ("mpc", 0),
                     ("replay", 20)]
    assert [c["mode"] for c in res.chunks] == ["mpc", "replay"]
    assert res.chunks[0]["backtracked"] and res.chunks[0]["tried"] == ["mpc"]
    assert res.backtracks == 1 and res.metrics.tau == STEPS
    # the abandoned branch counts: six plans of one rollout each over their windows
    assert res.metrics.sim_steps == be.steps_simulated - n0 == 40 + 20 * 3 + 40 + 20
    be.close()


def test_adaptive_retries_a_chunk_already_at_rl_with_new_draws(case, monkeypatch) -> None:
    """solve.retries: when the failing chunk's predecessor was committed at RL already (no
    mode left up the ladder), it is redone with new random draws (MPC, then RL) — here the
    second chunk is reachable only from a second RL plan of the first. With retries=0 the
    episode ends at the second chunk, as before."""
    from engine.solve import solver as S

    for retries in (0, 1):
        cfg = _cfg(f"solve.retries={retries}")
        pb = _mustard(case, cfg)
        be = CPURollout(pb.scene, threads=1)
        calls, rng_at, rl_first = [], [], []

        def fake(mode):
            def plan(ctx, win):
                p = plan_replay(ctx, win)
                calls.append((mode, win.k0))
                rng_at.append(float(ctx.rng.random()))  # the draws a planner would see
                if win.k0 == 0:
                    ok = mode == "rl"
                    if ok:
                        rl_first.append(1)
                else:
                    ok = mode == "replay" and len(rl_first) >= 2
                p.mode, p.feasible, p.tau = mode, ok, (win.w if ok else 5)
                return p
            return plan
        _use_planners(monkeypatch, {m: fake(m) for m in ("replay", "mpc", "rl")})
        res = S.solve(pb, be, cfg.solve, mode="adaptive")
        first = [("replay", 0), ("mpc", 0), ("rl", 0), ("replay", 20), ("mpc", 20), ("rl", 20)]
        if retries == 0:
            assert calls == first and res.metrics.tau < STEPS and res.backtracks == 0
        else:
            assert calls == first + [("mpc", 0), ("rl", 0), ("replay", 20)]
            assert rng_at[6] != rng_at[1]  # the retried MPC draws new samples
            assert res.chunks[0]["retry"] == 1 and res.chunks[0]["tried"] == ["mpc", "rl"]
            assert res.backtracks == 1 and res.metrics.tau == STEPS
        be.close()


def test_one_mode_mpc_retries_the_previous_chunk_with_new_draws(case, monkeypatch) -> None:
    """solve.retries for one-mode MPC: a chunk that would end the episode redoes the
    previous chunk with the same mode and new random draws, here making the second chunk
    reachable. With retries=0, the paper's one-pass MPC, the episode ends there; a window
    infeasible only past its first chunk commits, retries or not."""
    from engine.solve import solver as S

    for retries in (0, 2):
        cfg = _cfg(f"solve.retries={retries}")
        pb = _mustard(case, cfg)
        be = CPURollout(pb.scene, threads=1)
        calls, draws, first_plans = [], [], []

        def plan(ctx, win):
            p = plan_replay(ctx, win)
            calls.append(win.k0)
            draws.append(float(ctx.rng.random()))
            if win.k0 == 0:
                first_plans.append(1)
                ok = True
            else:  # the second chunk follows only the third plan of the first
                ok = len(first_plans) >= 3
            p.mode, p.feasible, p.tau = "mpc", ok, (win.w if ok else 5)
            return p
        _use_planners(monkeypatch, {"mpc": plan})
        res = S.solve(pb, be, cfg.solve, mode="mpc")
        if retries == 0:
            assert calls == [0, 20] and res.metrics.tau < STEPS and res.backtracks == 0
        else:
            assert calls == [0, 20, 0, 20, 0, 20]
            assert len(set(draws[::2])) == 3  # each redo of chunk 0 draws new samples
            assert res.chunks[0]["retry"] == 2 and res.chunks[0]["tried"] == ["mpc"]
            assert res.backtracks == 2 and res.metrics.tau == STEPS
            assert res.metrics.sim_steps == 3 * 40 + 3 * 20  # windows of 40 and 20 steps
        be.close()
    # a window infeasible only past its first chunk commits that chunk, as without retries
    cfg = _cfg("solve.retries=2")
    pb = _mustard(case, cfg, 60)
    be, calls = CPURollout(pb.scene, threads=1), []

    def late(ctx, win):
        p = plan_replay(ctx, win)
        calls.append(win.k0)
        ok = win.k0 != 20
        p.mode, p.feasible, p.tau = "mpc", ok, (win.w if ok else 25)
        return p
    _use_planners(monkeypatch, {"mpc": late})
    res = S.solve(pb, be, cfg.solve, mode="mpc")
    assert calls == [0, 20, 40] and res.backtracks == 0 and res.metrics.tau == 60
    be.close()


def test_one_mode_rl_retries_with_a_fresh_agent(case, monkeypatch) -> None:
    """Pure RL retries like MPC, but restarts from a new, untrained agent (its seed the
    replaced agent's plus the retry number): the warm-started one, only reseeded, lands on
    the same plans."""
    from engine.config import RLConfig
    from engine.solve import solver as S
    from engine.solve.rl import ResidualPPO

    cfg = _cfg("solve.retries=1")
    pb = _mustard(case, cfg)
    be, calls, agents = CPURollout(pb.scene, threads=1), [], []

    def plan(ctx, win):
        if ctx.rl_agent is None:
            ctx.rl_agent = ResidualPPO(4, 2, RLConfig(hidden=(4, 4), seed=7))
        agents.append(ctx.rl_agent)
        p = plan_replay(ctx, win)
        calls.append(win.k0)
        ok = win.k0 == 0 or ctx.rl_agent.cfg.seed == 8  # only after the restart
        p.mode, p.feasible, p.tau = "rl", ok, (win.w if ok else 5)
        return p
    _use_planners(monkeypatch, {"rl": plan})
    res = S.solve(pb, be, cfg.solve, mode="rl")
    assert calls == [0, 20, 0, 20] and res.backtracks == 1 and res.metrics.tau == STEPS
    assert agents[0] is agents[1] and agents[2] is not agents[0]
    assert res.chunks[0]["retry"] == 1
    x = np.random.default_rng(0).normal(size=(3, 4)).astype(np.float32)  # new weights
    assert not np.allclose(agents[0].act(x, True)[0], agents[2].act(x, True)[0])
    be.close()


def test_rl_agent_state_round_trips(tmp_path) -> None:
    """What a chunk checkpoint stores of the RL agent (named arrays in an npz, read back
    without pickle, + JSON) restores the same policy and key; a state whose arrays do not
    fit a freshly built agent of its sizes is refused."""
    from engine.config import RLConfig
    from engine.solve.rl import ResidualPPO
    from engine.solve.types import AgentState

    def through_npz(agent: ResidualPPO) -> AgentState:
        arrays, meta = agent.state().to_arrays("agent_")
        assert all(v.dtype != object for v in arrays.values())
        np.savez(tmp_path / "a.npz", **arrays)
        with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
            return AgentState.from_arrays(z, json.loads(json.dumps(meta)), "agent_")

    a = ResidualPPO(10, 4, RLConfig(hidden=(8, 8), seed=3, epochs=1, minibatches=1))
    rng = np.random.default_rng(0)
    x = rng.random((3, 10)).astype(np.float32)
    for trained in (False, True):
        if trained:  # one PPO update: the normaliser, optimiser state and key move on
            B, T = 4, 2
            obs = rng.random((B, T, 10)).astype(np.float32)
            act, ex = a.act(obs.reshape(B * T, 10))
            ex = {k: np.asarray(ex[k]).reshape(B, T, *np.shape(ex[k])[1:])
                  for k in ("log_prob", "raw_action", "distribution_params")}
            a.update(obs, act.reshape(B, T, 4), np.ones((B, T), np.float32),
                     np.ones((B, T), np.float32), np.zeros((B, T), np.float32), obs, ex)
        st = through_npz(a)
        b = ResidualPPO.from_state(st)
        ua, _ = a.act(x)  # sampled: the restored PRNG key draws the same noise
        ub, _ = b.act(x)
        np.testing.assert_array_equal(ua, ub)
        np.testing.assert_array_equal(a.act(x, True)[0], b.act(x, True)[0])
        assert b.cfg == a.cfg
    wrong = AgentState(st.kind, {**st.meta, "cfg": {**st.meta["cfg"], "hidden": [4, 4]}},
                       st.arrays)
    with pytest.raises(ValueError, match="does not match a ResidualPPO"):
        ResidualPPO.from_state(wrong)


def test_cheaper_plan_must_grip_where_the_reference_moves() -> None:
    """adaptive_require_grip: a feasible Replay window that does not hold the object while
    the reference moves it does not stop the ladder; one at rest, or gripping, does."""
    from types import SimpleNamespace

    from engine.config import SolveConfig
    from engine.sim.rollout import Trajectory
    from engine.solve.solver import _suffices
    from engine.solve.types import Window, WindowPlan

    w = 10
    ref = np.zeros((w + 1, 1, 3))
    ref[6:, 0, 2] = 0.02  # the reference lifts the object from step 5 on
    cfg = SolveConfig(adaptive_require_grip=True)
    ctx = SimpleNamespace(cfg=cfg, problem=SimpleNamespace(
        reference=SimpleNamespace(obj_pos=ref)))
    win = Window(0, w, np.zeros((1, 3)), np.zeros((w, 18)), np.zeros(18), ref[0],
                 np.array([[1.0, 0, 0, 0]]))

    def plan(grip_from: int) -> WindowPlan:
        c = np.zeros((1, w, 1), bool)
        c[:, grip_from:] = True
        tr = Trajectory(np.zeros((1, w, 5)), np.zeros((1, w, 1, 3)), np.zeros((1, w, 1, 4)),
                        c, c, 1)
        return WindowPlan("replay", np.zeros((w, 18)), tr, np.full(w, 0.1), w, 1.0, True, w)
    assert not _suffices(ctx, win, plan(grip_from=w))  # never grips while lifted
    assert _suffices(ctx, win, plan(grip_from=4))
    assert SolveConfig().adaptive_require_grip  # the default
    cfg_off = SimpleNamespace(**{**vars(ctx), "cfg": SolveConfig(adaptive_require_grip=False)})
    assert _suffices(cfg_off, win, plan(grip_from=w))  # off: feasible is enough


def _solve_import_graph(root) -> dict[str, set[str]]:
    """engine.solve's modules → the engine.solve modules each imports (top-level and
    function-level ``import`` / ``from ... import`` statements, read with ``ast``)."""
    import ast
    from pathlib import Path

    pkg_dir = Path(root) / "engine" / "solve"
    mods = {}
    for p in sorted(pkg_dir.rglob("*.py")):
        parts = ("engine", "solve", *p.relative_to(pkg_dir).with_suffix("").parts)
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        package = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(p.read_text("utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = ".".join(base[:len(base) - node.level + 1])
                    mod = f"{base}.{node.module}" if node.module else base
                else:
                    mod = node.module or ""
                # ``from X import y``: module X.y where y is one, else X itself
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod
                           for a in node.names]
            graph[m] |= {t for t in targets if t in mods and t != m}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (as a path that ends where it starts), or None."""
    state: dict[str, int] = {}  # 1: on the DFS path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n not in state and (c := visit(n)):
                return c
        state[m] = 2
        path.pop()
        return None
    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_solve_modules_import_without_a_cycle() -> None:
    """engine.solve's import graph (every import statement, function-level ones included:
    no import hidden in a function to dodge a circle) is acyclic; the planners and the
    checkpoint import only the types; the types import no other engine.solve module; and
    every module imports on its own in a fresh interpreter."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    graph = _solve_import_graph(root)
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"
    assert {"engine.solve.types", "engine.solve.solver", "engine.solve.checkpoint",
            "engine.solve.replay", "engine.solve.mpc", "engine.solve.rl"} <= set(graph)
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert graph["engine.solve.types"] == set()
    for m in ("checkpoint", "replay", "mpc", "rl"):
        assert graph[f"engine.solve.{m}"] == {"engine.solve.types"}, m
    env = {**os.environ, "PYTHONPATH": str(root)}
    # one interpreter per module, all started at once (each is mostly the import of JAX
    # and MuJoCo: on 2 cores, together they take about half as long as one after another)
    procs = {m: subprocess.Popen([sys.executable, "-c", f"import {m}"], cwd=root, env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for m in sorted(graph)}
    for m, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"import {m}: {err[-2000:]}"


def test_loop_state_round_trips_through_arrays(tmp_path) -> None:
    """LoopState.to_arrays / from_arrays (the checkpoint's layout) give back every field,
    the snapshot's generator state and agent included, through an npz read without
    pickle; copy() shares no array with the original."""
    from engine.solve.types import AgentState, LoopState, Snapshot

    rng = np.random.default_rng(4)
    rng.random(3)
    outs = dict(ctrl=[np.ones((2, 3)), np.zeros((1, 3))], q=[np.ones((2, 5)), np.ones((1, 5))],
                p=[np.ones((2, 1, 3))] * 2, quat=[np.ones((2, 1, 4))] * 2,
                e=[np.full(2, 0.5), np.full(1, 0.25)], c=[np.array([True, False]),
                                                           np.array([True])])
    from engine.solve.types import ChunkOutputs
    snap_st = LoopState(20, np.arange(6.0), np.ones(3), np.zeros((40, 3)), np.full(4, 0.5),
                        sim=100,
                        chunks=[dict(start=0, mode="replay", tried=["replay"])])
    agent = AgentState("residual_ppo", dict(obs_size=2), {".key": np.array([1, 2], np.uint32)})
    st = LoopState(40, np.arange(6.0) + 1, np.ones(3) * 2, np.ones((40, 3)),
                   np.arange(4.0) - 1.5, sim=250,
                   tau_fail=None, chunks=[dict(start=0), dict(start=20, tau=20)],
                   ladder_from=0, backtracks=2, retries=1,
                   snap=Snapshot(snap_st, rng.bit_generator.state, agent, level=1),
                   wall_s=3.5, out=ChunkOutputs(**outs))
    arrays, meta = st.to_arrays("loop_")
    np.savez(tmp_path / "s.npz", **arrays)
    with np.load(tmp_path / "s.npz", allow_pickle=False) as z:
        back = LoopState.from_arrays(dict(z), json.loads(json.dumps(meta)), "loop_")
    for k in ("k0", "sim", "tau_fail", "chunks", "ladder_from", "backtracks", "retries",
              "wall_s"):
        assert getattr(back, k) == getattr(st, k), k
    for k in ("state", "prev", "nominal", "warm"):
        np.testing.assert_array_equal(getattr(back, k), getattr(st, k))
    np.testing.assert_array_equal(back.snap.st.warm, snap_st.warm)
    for k, v in st.out.concatenated().items():
        np.testing.assert_array_equal(back.out.concatenated()[k], v)
    assert back.snap.level == 1 and back.snap.st.k0 == 20 and back.snap.st.snap is None
    assert back.snap.rng == rng.bit_generator.state
    np.testing.assert_array_equal(back.snap.agent.arrays[".key"], [1, 2])
    g = np.random.default_rng()
    g.bit_generator.state = back.snap.rng
    assert g.random() == rng.random()
    c = st.copy()
    assert c.snap is None and c.redo is None and c.chunks == st.chunks
    c.state[0], c.nominal[0, 0], c.warm[0] = -1.0, -1.0, 9.0
    c.chunks[0]["start"] = 99
    c.out.e.append(np.zeros(1))
    assert st.state[0] == 1.0 and st.nominal[0, 0] == 1.0 and st.chunks[0]["start"] == 0
    assert st.warm[0] == -1.5
    assert len(st.out.e) == 2


def test_checkpoint_of_an_older_version_or_crafted_is_not_loaded(case, tmp_path, caplog,
                                                                 monkeypatch) -> None:
    """A chunks.npz in the pickle-based layout of earlier versions (meta without a format
    version) is not unpickled: a one-line warning, and the solve starts from step 0 with
    the same result as without a checkpoint; so is one of format 2 (no constraint warm
    start: resuming it would not continue the executed trajectory). A crafted file (an
    object array) is refused without unpickling anything, the same way."""
    import logging
    import pickle

    from engine.solve.checkpoint import FILE, FORMAT, fingerprint

    cfg = _cfg()
    pb = _mustard(case, cfg)
    be = CPURollout(pb.scene, threads=1)
    ref = solve(pb, be, cfg.solve, mode="mpc")
    fp = fingerprint(pb, cfg.solve, "mpc")
    unpickled = []

    def no_unpickling(*a, **k):
        unpickled.append(1)
        raise AssertionError("unpickled")
    monkeypatch.setattr(pickle, "load", no_unpickling)
    monkeypatch.setattr(pickle, "loads", no_unpickling)

    def meta_bytes(meta: dict) -> np.ndarray:
        return np.frombuffer(json.dumps(meta).encode(), np.uint8)
    nu = pb.reference.ctrl.shape[1]
    s0 = pb.scene.initial_state()
    old = dict(fingerprint=fp, wall_s=1.0, rng=np.random.default_rng(0).bit_generator.state,
               loop=dict(k0=20, sim=320, tau_fail=None, chunks=[dict(start=0, steps=20)],
                         ladder_from=0, backtracks=0, retries=0, has_out=True))
    layouts = {
        "older version": dict(meta=meta_bytes(old), agents=np.frombuffer(b"\x80\x04N.", np.uint8),
                              state=s0, prev=pb.reference.ctrl[20], nominal=pb.reference.ctrl[1:],
                              out_ctrl=pb.reference.ctrl[1:21], out_q=np.zeros((20, 5)),
                              out_p=np.zeros((20, 1, 3)), out_quat=np.zeros((20, 1, 4)),
                              out_e=np.zeros(20), out_c=np.zeros(20, bool)),
        "older version, format 2": dict(
            meta=meta_bytes(dict(format=2, fingerprint=fp, loop=old["loop"], agent=None)),
            loop_state=s0, loop_prev=pb.reference.ctrl[20], loop_nominal=pb.reference.ctrl[1:]),
        "unreadable": dict(meta=meta_bytes(dict(format=FORMAT, fingerprint=fp)),
                           loop_state=np.array([{"k0": 20}], dtype=object)),
    }
    for why, arrays in layouts.items():
        d = tmp_path / why.replace(" ", "_").replace(",", "")
        d.mkdir()
        np.savez(d / FILE, **arrays)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="egoengine.solve"):
            res = solve(pb, be, cfg.solve, mode="mpc", checkpoint=d)
        warn = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
        assert len(warn) == 1 and str(d / FILE) in warn[0], warn
        assert "starting the solve from step 0" in warn[0] and "\n" not in warn[0]
        if why.startswith("older version"):
            assert "was made by an older version of EgoEngine" in warn[0]
        else:
            assert "unreadable" in warn[0]
        assert res.resumed_at is None and not unpickled
        assert res.metrics.tau == ref.metrics.tau
        assert res.metrics.sim_steps == ref.metrics.sim_steps
        np.testing.assert_array_equal(res.ctrl, ref.ctrl)
        with np.load(d / FILE, allow_pickle=False) as z:  # overwritten in the new layout
            assert json.loads(z["meta"].tobytes())["format"] == FORMAT
            assert "agents" not in z.files
    be.close()
