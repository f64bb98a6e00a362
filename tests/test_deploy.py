"""The deployed setup with a real Prefect server: ``prefect server start`` on 127.0.0.1, the
``egoengine-process`` work pool, ``prefect deploy --all`` from prefect.yaml, a process
worker, and a convert run triggered through the API — the path the UI's "Run" button takes.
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


def test_deployment_on_a_process_pool(tmp_path: Path) -> None:
    from engine.synth.generate import synthesize

    ep = tmp_path / "flower"
    synthesize("flower", 0, ep, SynthConfig(width=96, height=72, preview=False,
                                            write_stereo=False, write_object_poses=True),
               seconds=5.7)
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    env = {**os.environ, "PREFECT_HOME": str(tmp_path / "prefect-home"),
           "PREFECT_API_URL": api, "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
           "EGOENGINE_ROOT": str(REPO)}
    procs: list[subprocess.Popen] = []

    def spawn(*args: str, log: str) -> subprocess.Popen:
        p = subprocess.Popen([str(BIN / "prefect"), *args], cwd=REPO, env=env,
                             stdout=open(tmp_path / log, "w"), stderr=subprocess.STDOUT,
                             start_new_session=True)
        procs.append(p)
        return p

    def prefect(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
        return subprocess.run([str(BIN / "prefect"), *args], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=timeout)

    try:
        server = spawn("server", "start", "--host", "127.0.0.1", "--port", str(port),
                       log="server.log")
        _wait_healthy(api, server)
        r = prefect("work-pool", "create", "egoengine-process", "--type", "process")
        assert r.returncode == 0, r.stdout + r.stderr
        r = prefect("--no-prompt", "deploy", "--all")
        assert r.returncode == 0, r.stdout + r.stderr
        spawn("worker", "start", "--pool", "egoengine-process", log="worker.log")
        store = tmp_path / "store"
        params = {"videos": [str(ep)], "store": str(store),
                  "overrides": ["solve.mode=replay", "solve.preview=false",
                                "retarget.overlay_video=false"], "retries": 0}
        r = prefect("deployment", "run", "convert/convert", "--param",
                    f"params={json.dumps(params)}", "--watch", "--watch-timeout", "400",
                    timeout=450)
        log = (tmp_path / "worker.log").read_text()
        assert r.returncode == 0, r.stdout + r.stderr + log
        assert "Completed" in r.stdout
        assert "[1/1] flower_seed0: ok" in log
        for stage in ("ingest", "twin", "retarget", "solve"):
            assert [p for p in (store / "artifacts" / stage).iterdir()
                    if not p.name.startswith(".")], stage
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=20)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(p.pid, signal.SIGKILL)
