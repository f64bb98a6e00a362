"""The deployed setup with a real Prefect server: ``prefect server start`` on 127.0.0.1, the
``egoengine-process`` work pool, ``prefect deploy --all`` from prefect.yaml, process
workers, and convert runs triggered through the API — the path the UI's "Run" button takes;
two workers on one pool converting into one store.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from engine.config import SynthConfig

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_healthy(url: str, proc: subprocess.Popen, timeout_s: float = 180) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, "prefect server exited"
        try:
            with urllib.request.urlopen(url + "/health", timeout=2) as r:
                if r.read().strip() == b"true":
                    return
        except OSError:
            pass
        time.sleep(1)
    raise AssertionError("prefect server did not become healthy")


class PrefectStack:
    """A real local deployment for tests: ``prefect server start`` on a free port of
    127.0.0.1, the ``egoengine-process`` pool, ``prefect deploy --all`` and process workers.
    Use as a context manager; everything it started is stopped on exit."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        port = _free_port()
        self.ui, self.api = f"http://127.0.0.1:{port}", f"http://127.0.0.1:{port}/api"
        self.port = port
        self.env = {**os.environ, "PREFECT_HOME": str(tmp / "prefect-home"),
                    "PREFECT_API_URL": self.api, "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
                    "EGOENGINE_ROOT": str(REPO)}
        self.procs: list[subprocess.Popen] = []

    def spawn(self, *args: str, log: str) -> subprocess.Popen:
        p = subprocess.Popen([str(BIN / "prefect"), *args], cwd=REPO, env=self.env,
                             stdout=open(self.tmp / log, "w"), stderr=subprocess.STDOUT,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def prefect(self, *args: str, timeout: float = 180) -> subprocess.CompletedProcess:
        return subprocess.run([str(BIN / "prefect"), *args], cwd=REPO, env=self.env,
                              capture_output=True, text=True, timeout=timeout)

    def worker(self, name: str, limit: int | None = None) -> subprocess.Popen:
        extra = ["--limit", str(limit)] if limit else []
        return self.spawn("worker", "start", "--pool", "egoengine-process", "--name", name,
                          *extra, log=f"{name}.log")

    def __enter__(self) -> "PrefectStack":
        try:
            server = self.spawn("server", "start", "--host", "127.0.0.1", "--port",
                                str(self.port), log="server.log")
            _wait_healthy(self.api, server)
            for args in (("work-pool", "create", "egoengine-process", "--type", "process"),
                         ("--no-prompt", "deploy", "--all")):
                r = self.prefect(*args)
                assert r.returncode == 0, r.stdout + r.stderr
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        # the workers first, all at once (each takes a while to shut down), then the server
        for group in (self.procs[1:], self.procs[:1]):
            for p in group:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + 20
            for p in group:
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    try:
                        os.killpg(p.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass


def _episode(tmp: Path, task: str, seed: int) -> Path:
    from engine.synth.generate import synthesize
    ep = tmp / f"{task}_{seed}"
    synthesize(task, seed, ep, SynthConfig(width=96, height=72, preview=False,
                                           write_stereo=False, write_object_poses=True),
               seconds=5.7)
    return ep


FAST = ["solve.mode=replay", "solve.preview=false", "retarget.overlay_video=false",
        "visual.preview=false", "visual.measure=false"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PrefectStack]:
    """One deployment for this module's tests (the server start-up, ``prefect deploy``
    and the workers' start and stop are much of the module's time): two process workers
    ``w1``, ``w2`` on the pool, one run at a time each."""
    with PrefectStack(tmp_path_factory.mktemp("stack")) as s:
        s.worker("w1", limit=1)
        s.worker("w2", limit=1)
        yield s


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """flower_0 and mustard_1, made once for the module (the runs only read them)."""
    tmp = tmp_path_factory.mktemp("episodes")
    return {"flower": _episode(tmp, "flower", 0), "mustard": _episode(tmp, "mustard", 1)}


def _worker_logs(stack: PrefectStack) -> dict[str, str]:
    return {w: (stack.tmp / f"{w}.log").read_text() for w in ("w1", "w2")}


def test_deployment_on_a_process_pool(stack: PrefectStack, episodes: dict[str, Path],
                                      tmp_path: Path) -> None:
    ep = episodes["flower"]
    store = tmp_path / "store"
    params = {"videos": [str(ep)], "store": str(store), "overrides": FAST, "retries": 0}
    r = stack.prefect("deployment", "run", "convert/convert", "--param",
                      f"params={json.dumps(params)}", "--watch", "--watch-timeout", "400",
                      timeout=450)
    log = "".join(_worker_logs(stack).values())
    assert r.returncode == 0, r.stdout + r.stderr + log
    assert "Completed" in r.stdout
    assert "[1/1] flower_seed0: ok" in log
    for stage in ("ingest", "twin", "retarget", "solve", "render", "commit"):
        assert [p for p in (store / "artifacts" / stage).iterdir()
                if not p.name.startswith(".")], stage


def test_two_workers_convert_a_batch_into_one_store(stack: PrefectStack,
                                                    episodes: dict[str, Path],
                                                    tmp_path: Path) -> None:
    """Two process workers on one pool (one run at a time each) take two convert runs at
    once and write one store: both land, each worker ran one of them."""
    eps = [episodes["flower"], episodes["mustard"]]
    store = tmp_path / "store"
    # both workers must be polling before the runs exist, or on a loaded machine the
    # first one up can finish one run and take the second before the other starts
    deadline = time.monotonic() + 180
    while True:
        req = urllib.request.Request(
            f"{stack.api}/work_pools/egoengine-process/workers/filter", data=b"{}",
            headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=20) as resp:
            online = {w["name"] for w in json.loads(resp.read())}
        if {"w1", "w2"} <= online:
            break
        assert time.monotonic() < deadline, f"workers not online: {online}"
        time.sleep(1)
    ids = []
    for ep in eps:
        params = {"videos": [str(ep)], "store": str(store), "overrides": FAST,
                  "retries": 0}
        r = stack.prefect("deployment", "run", "convert/convert", "--param",
                          f"params={json.dumps(params)}")
        assert r.returncode == 0, r.stdout + r.stderr
        ids.append(r.stdout.split("UUID:")[1].split()[0])
    deadline = time.monotonic() + 600
    states: dict[str, str] = {}
    while time.monotonic() < deadline:
        for i in ids:
            with urllib.request.urlopen(f"{stack.api}/flow_runs/{i}", timeout=20) as resp:
                states[i] = json.loads(resp.read())["state_type"]
        if all(v in ("COMPLETED", "FAILED", "CRASHED") for v in states.values()):
            break
        time.sleep(2)
    logs = _worker_logs(stack)
    assert set(states.values()) == {"COMPLETED"}, (states, logs)
    # each worker ran exactly one of the two runs. Both may try to claim the same run; the
    # server lets one win, and the loser logs "Aborted submission of flow run '<id>'"
    ran = {w: [i for i in ids if f"submitting flow run '{i}'" in log
               and f"Aborted submission of flow run '{i}'" not in log]
           for w, log in logs.items()}
    assert sorted(len(v) for v in ran.values()) == [1, 1], ran
    for stage in ("ingest", "twin", "retarget", "solve", "render", "commit"):
        assert len([p for p in (store / "artifacts" / stage).iterdir()
                    if not p.name.startswith(".")]) == 2, stage
    from engine.store.store import DatasetStore
    assert len(DatasetStore(store).episodes()) == 2  # both committed into the one store
