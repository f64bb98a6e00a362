"""The dataset store on object storage (an fsspec URL) against a local S3-compatible
server (moto's; tests/conftest.py): the commit protocol, the ``egoengine store`` CLI
(concurrent writer processes: tests/test_store.py, on a folder and on S3), and the convert flow writing its episodes to S3 while its
stage artifacts stay in a local work folder."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from engine.store import store as store_mod
from engine.store.store import DatasetStore, EpisodeNotFoundError, StoreError
from tests.test_store import ROBOT, T, attempt_dirs, make_episode

REPO = Path(__file__).resolve().parents[1]


def fresh(bucket: str) -> str:
    return f"{bucket}/{uuid.uuid4().hex[:8]}"


def test_round_trip_recommit_gc_on_s3(s3_bucket: str) -> None:
    url = fresh(s3_bucket)
    with pytest.raises(StoreError, match="no such dataset store"):
        DatasetStore(url)
    store = DatasetStore(url, create=True)
    assert store.is_remote and DatasetStore(url).episodes() == []
    ep = make_episode(1)
    first = store.write_episode("ep_1", **ep)
    [info] = DatasetStore(url, read_only=True).episodes()  # another opener sees it at once
    assert (info.id, info.frames, info.attempt, info.sr) == ("ep_1", T, first, 1.0)
    r = store.open_episode("ep_1")
    np.testing.assert_array_equal(r.rgb[...], ep["rgb"])
    np.testing.assert_array_equal(r.robot_visible_mask[...], ep["robot_visible_mask"])
    np.testing.assert_allclose(r.object_poses[...], ep["object_poses"])
    # a crashed writer's attempt is invisible and collected
    store._write_attempt("ep_2", "0" * 32, store_mod.validate_episode_inputs(**make_episode(2)))
    assert not store.has_episode("ep_2")
    with pytest.raises(EpisodeNotFoundError):
        store.open_episode("ep_2")
    second = store.write_episode("ep_1", **make_episode(3, frames=T + 1), **ROBOT)  # last wins
    assert store.open_episode("ep_1").attempt == second and store.episodes()[0].frames == T + 1
    assert store.episodes()[0].robot_type == ROBOT["robot_type"]
    assert store.open_episode("ep_1").action_names == ROBOT["action_names"]
    assert store.gc() == []  # within the grace period
    assert sorted(store.gc(grace_s=0)) == sorted([f"ep_1/{first}", f"ep_2/{'0' * 32}"])
    assert attempt_dirs(store) == [f"ep_1/{second}"]
    with pytest.raises(StoreError, match="read-only"):
        DatasetStore(url, read_only=True).write_episode("x", **make_episode(4))


def test_cli_store_info_on_s3(s3_bucket: str) -> None:
    url = fresh(s3_bucket)
    DatasetStore(url, create=True).write_episode("ep_9", **make_episode(9))
    r = subprocess.run([sys.executable, "-m", "engine.cli", "store", "info", url, "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["root"] == url and [e["id"] for e in info["episodes"]] == ["ep_9"]
    r = subprocess.run([sys.executable, "-m", "engine.cli", "store", "info", url + "-none"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "no such dataset store" in r.stderr
