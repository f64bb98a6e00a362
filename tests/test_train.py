"""Training a policy from the store (engine/policy/train.py, flows/train.py, ``egoengine
train``): episode selection and its one error, the flow's model folder (loads, predicts, has
its loss curve), Cached re-runs, and a training process killed with SIGKILL after its first
checkpoint that resumes from it and ends with the weights of an uninterrupted run.

Stores are written by ``DatasetStore.write_episode``; the policy is tiny (32x32 frames, the
full ResNet-18 trunk, one-layer transformers), one torch thread (see test_policy.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from engine.cli import main
from engine.policy import PolicyConfig
from engine.policy.io import load_policy
from engine.policy.train import (STAGE, EmptySelectionError, EpisodeSelection, plan_training,
                                 select_episodes, step_batches, train_policy)
from engine.store.artifacts import ArtifactStore
from engine.store.store import DatasetStore

pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry._logs module:DeprecationWarning")

REPO = Path(__file__).resolve().parents[1]
H, W, D, A = 24, 32, 5, 4  # stored frame size (px), proprio / action columns
TINY = dict(image_size_px=[32, 32], visual_tokens=4, proprio_tokens=4, context_tokens=2,
            hidden_dim=32, heads=2, mlp_ratio=2.0, encoder_layers=1, decoder_layers=1,
            dropout=0.1, chunk_length=4, lr=3e-3, batch_size=4)
TINY_SET = [f"{k}={json.dumps(v)}" for k, v in TINY.items()]


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def write(store: DatasetStore, eid: str, seed: int, frames: int, *, task: str = "mustard",
          source: str = "synthetic", success: bool = True) -> None:
    rng = np.random.default_rng(seed)
    store.write_episode(
        eid, rgb=rng.integers(0, 256, (frames, H, W, 3), dtype=np.uint8),
        proprio=rng.normal(size=(frames, D)).astype(np.float32),
        action=(1.0 + 0.1 * rng.normal(size=(frames, A))).astype(np.float32),
        object_poses=np.tile(np.eye(4), (frames, 1, 1, 1)), object_names=["box"], fps=30.0,
        source=source, task=task, metrics={"success": success}, provenance={},
        robot_type="test_hand", proprio_names=[f"q{i}" for i in range(D)],
        action_names=[f"a{i}" for i in range(A)])


@pytest.fixture
def store(tmp_path: Path) -> DatasetStore:
    """Four episodes: two mustard (one failed), one drawer, one from another source."""
    s = DatasetStore(tmp_path / "store", create=True)
    write(s, "m0", 0, 6)
    write(s, "m1", 1, 5, success=False)
    write(s, "d0", 2, 5, task="drawer")
    write(s, "t0", 3, 4, source="taco")
    return s


def ids(store: DatasetStore, **filters: Any) -> list[str]:
    return [e.id for e in select_episodes(store, EpisodeSelection(**filters))]


def test_selection_filters_and_the_empty_selection_error(store: DatasetStore) -> None:
    assert ids(store) == ["d0", "m0", "m1", "t0"]
    assert ids(store, task="mustard") == ["m0", "m1", "t0"]
    assert ids(store, task="mustard", success_only=True) == ["m0", "t0"]
    assert ids(store, source="taco") == ["t0"]
    assert ids(store, episodes=["m1", "d0"]) == ["d0", "m1"]
    with pytest.raises(EmptySelectionError) as e:
        select_episodes(store, EpisodeSelection(task="drawer", success_only=True,
                                                source="taco"))
    msg = str(e.value)
    assert str(store.root) in msg and "task='drawer'" in msg and "source='taco'" in msg \
        and "success_only" in msg and "4 committed" in msg
    with pytest.raises(EmptySelectionError, match=r"no committed episode\(s\) \['zz'\]"):
        select_episodes(store, EpisodeSelection(episodes=["m0", "zz"]))
    # the key follows the selected episodes' committed attempts and the config
    config = PolicyConfig(**TINY)
    key = plan_training(store, config, EpisodeSelection(task="mustard"), 5).key
    assert plan_training(store, config, EpisodeSelection(episodes=["m0", "m1", "t0"]),
                         5).key == key
    assert plan_training(store, config, EpisodeSelection(task="mustard"), 6).key != key
    assert plan_training(store, PolicyConfig(**{**TINY, "lr": 1e-3}),
                         EpisodeSelection(task="mustard"), 5).key != key
    write(store, "m1", 1, 5, success=False)  # the same content, re-committed: a new attempt
    assert plan_training(store, config, EpisodeSelection(task="mustard"), 5).key != key


def test_step_batches_are_epochs_of_permutations() -> None:
    batches = list(step_batches(10, 4, seed=7, start=0, stop=5))  # 20 samples: 2 epochs
    flat = [i for b in batches for i in b]
    assert sorted(flat[:10]) == list(range(10)) and sorted(flat[10:]) == list(range(10))
    assert flat[:10] != flat[10:]
    assert list(step_batches(10, 4, seed=7, start=3, stop=5)) == batches[3:]
    assert list(step_batches(10, 4, seed=8, start=0, stop=5)) != batches


def test_flow_trains_a_model_folder_and_a_rerun_is_cached(store: DatasetStore,
                                                          tmp_path: Path) -> None:
    from prefect.artifacts import Artifact

    from flows.train import TrainParams, listening, train

    params = TrainParams(store=str(store.root), out=str(tmp_path / "model"), task="mustard",
                         success_only=True, steps=4, checkpoint_every=2, overrides=TINY_SET,
                         num_workers=0, retries=0)
    seen: list[int] = []
    with listening(lambda p: seen.append(p.step)):
        state = train(params, return_state=True)
    assert state.is_completed(), state.message
    summary = state.result()
    assert summary["status"] == "ok" and summary["episodes"] == ["m0", "t0"]
    assert summary["frames"] == 10 and summary["resumed_from"] == 0
    assert seen == [0, 1, 2, 3, 4]
    out = Path(summary["out"])
    policy = load_policy(out)
    rgb = torch.zeros((2, 32, 32, 3), dtype=torch.uint8)
    actions = policy.sample({"rgb": rgb, "proprio": torch.zeros(2, D)},
                            generator=torch.Generator().manual_seed(0))
    assert actions.shape == (2, 4, A) and torch.isfinite(actions).all()
    loss = json.loads((out / "loss.json").read_text())
    assert loss["step"] == [1, 2, 3, 4] and len(loss["loss"]) == 4
    assert loss["loss"][-1] == summary["final_loss"]
    import cv2
    assert cv2.imread(str(out / "loss.png")).shape == (360, 640, 3)
    record = json.loads((out / "train.json").read_text())
    assert record["attempts"] == {e.id: e.attempt for e in store.episodes()
                                  if e.id in ("m0", "t0")}
    model = Path(summary["model"])  # the committed artifact, out is a copy of it
    assert ArtifactStore(store.root).lookup(STAGE, summary["key"]) is not None
    assert model.parent == store.root / "artifacts" / STAGE
    assert not (model.parent / f".work-{summary['key']}").exists()  # checkpoints removed
    markdown = Artifact.get("train-loss")
    assert markdown is not None and "| 4 |" in str(markdown.data)

    again = train(params, return_state=True)
    assert again.is_completed()
    cached = again.result()
    assert cached["status"] == "cached" and cached["key"] == summary["key"]
    [task_run] = _task_states(again)
    assert task_run == "Cached"
    # other steps: another key, trains again
    other = train(params.model_copy(update={"steps": 2}), return_state=True).result()
    assert other["status"] == "ok" and other["key"] != summary["key"]


def _task_states(flow_state: Any) -> list[str]:
    from prefect import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId
    from prefect.utilities.asyncutils import run_coro_as_sync

    async def read() -> list[str]:
        async with get_client() as client:
            runs = await client.read_task_runs(flow_run_filter=FlowRunFilter(
                id=FlowRunFilterId(any_=[flow_state.state_details.flow_run_id])))
        return [r.state.name for r in runs if r.state is not None]
    return run_coro_as_sync(read())


def test_cli_train(store: DatasetStore, tmp_path: Path,
                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m"
    argv = ["train", "--store", str(store.root), "--out", str(out), "--steps", "3",
            "--checkpoint-every", "2", "--workers", "0", "--retries", "0", "--task", "drawer",
            *[a for s in TINY_SET for a in ("--set", s)]]
    assert main([*argv, "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["episodes"] == ["d0"] and summary["out"] == str(out)
    assert (out / "model.safetensors").is_file()
    bar = [line for line in captured.err.splitlines() if line.startswith("[train] ")]
    assert bar[-1].startswith("[train] 3/3 steps  loss ") and "ETA 0:00:00" in bar[-1]
    assert main(argv) == 0  # cached; the table
    assert "cached" in capsys.readouterr().out
    # an empty selection and a bad config key are one line each, exit 2
    assert main([*argv[:-len(TINY_SET) * 2], "--source", "aria"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no committed episode matches" in err[0] and "aria" in err[0]
    assert main([*argv, "--set", "hiden_dim=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "egoengine train: config error: override: hiden_dim: unknown key (known: ") \
        and "hidden_dim" in err[0]
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    assert main([*argv[:4], str(junk), *argv[5:]]) == 2  # --out: not a model folder
    assert "--out" in capsys.readouterr().err and (junk / "notes.txt").is_file()
    if not torch.cuda.is_available():
        assert main([*argv, "--device", "cuda"]) == 2
        assert "sees no CUDA device" in capsys.readouterr().err


CHILD = """
import json, sys, torch
torch.set_num_threads(1)
from engine.policy import PolicyConfig
from engine.policy.train import train_policy
store, work, config = sys.argv[1], sys.argv[2], PolicyConfig(**json.loads(sys.argv[3]))
train_policy(store, None, config, steps=int(sys.argv[4]), checkpoint_every=2, work=work)
"""


def test_kill9_resumes_from_the_last_checkpoint(store: DatasetStore, tmp_path: Path) -> None:
    """A training process killed with SIGKILL after its first checkpoint: the next run
    starts at the newest complete checkpoint (not 0), and ends with bit-identical weights
    and losses to an uninterrupted run of the same seed (the batches, noise and dropout of
    step s depend only on (seed, s); one thread, the same machine)."""
    steps, config = 6, PolicyConfig(**TINY)
    work = tmp_path / "work"
    plan = plan_training(store, config, EpisodeSelection(), steps)
    work_dir = ArtifactStore(work).work_dir(STAGE, plan.key)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(store.root), str(work),
                             json.dumps(TINY), str(steps)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    try:
        while not (work_dir / "step-00000002" / "state.json").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint was written"
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert ArtifactStore(work).lookup(STAGE, plan.key) is None  # nothing committed
    done = max(int(p.name.split("-")[1]) for p in work_dir.glob("step-*"))
    assert 2 <= done < steps

    seen: list[int] = []
    resumed = train_policy(store, tmp_path / "resumed", config, steps=steps,
                           checkpoint_every=2, work=work,
                           progress=lambda p: seen.append(p.start))
    assert resumed["resumed_from"] == done and set(seen) == {done}
    reference = train_policy(store, tmp_path / "reference", config, steps=steps,
                             checkpoint_every=2, work=tmp_path / "work-ref")
    assert reference["resumed_from"] == 0 and reference["key"] == resumed["key"]
    from safetensors.torch import load_file

    a = load_file(str(tmp_path / "resumed" / "model.safetensors"))
    b = load_file(str(tmp_path / "reference" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    losses = [json.loads((tmp_path / n / "loss.json").read_text())["loss"]
              for n in ("resumed", "reference")]
    assert losses[0] == losses[1] and len(losses[0]) == steps


def test_a_damaged_checkpoint_falls_back_to_the_older_one(store: DatasetStore,
                                                          tmp_path: Path) -> None:
    """Checkpoints round-trip model + AdamW state through safetensors + JSON; an unreadable
    newest one is skipped (and leaves nothing of itself in the policy); only the newest
    two are kept."""
    from torch.utils.data import DataLoader

    from engine.policy.data import policy_dataset
    from engine.policy.modeling import FlowMatchingPolicy, make_optimizer, train_step
    from engine.policy.normalize import compute_stats
    from engine.policy.train import load_latest_checkpoint, save_checkpoint

    config, key = PolicyConfig(**TINY), "k" * 64
    stats = compute_stats(store)
    batch = next(iter(DataLoader(policy_dataset(store, config, stats), batch_size=4)))
    policy = FlowMatchingPolicy(config, stats)
    opt = make_optimizer(policy)
    train_step(policy, opt, batch)
    work = tmp_path / "ckpt"
    save_checkpoint(work, key, 2, policy, opt, [1.0, 0.5])
    at_2 = {k: v.clone() for k, v in policy.state_dict().items()}
    exp_avg_2 = [opt.state[p]["exp_avg"].clone() for p in policy.parameters()]
    train_step(policy, opt, batch)
    save_checkpoint(work, key, 4, policy, opt, [1.0, 0.5, 0.4, 0.3])
    (work / "step-00000004" / "optimizer.safetensors").write_bytes(b"damaged")

    fresh = FlowMatchingPolicy(config, stats)
    fresh_opt = make_optimizer(fresh)
    assert load_latest_checkpoint(work, "x" * 64, fresh, fresh_opt) is None  # other key
    assert load_latest_checkpoint(work, key, fresh, fresh_opt) == (2, [1.0, 0.5])
    assert all(torch.equal(v, at_2[k]) for k, v in fresh.state_dict().items())
    assert all(torch.equal(fresh_opt.state[p]["exp_avg"], e)
               for p, e in zip(fresh.parameters(), exp_avg_2))
    assert fresh_opt.param_groups[0]["betas"] == opt.param_groups[0]["betas"]
    save_checkpoint(work, key, 6, policy, opt, [0.0] * 6)
    assert sorted(p.name for p in work.iterdir()) == ["step-00000004", "step-00000006"]
