"""Session setup: Prefect runs in ephemeral mode with a throw-away home.

Prefect reads its settings when it is first imported, so the environment is set here,
before any test module (or the flows they import) is collected.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


def pytest_configure(config: pytest.Config) -> None:
    home = tempfile.mkdtemp(prefix="egoengine-prefect-home-")
    os.environ["PREFECT_HOME"] = home
    os.environ.pop("PREFECT_API_URL", None)  # no server: ephemeral mode
    os.environ.pop("PREFECT_PROFILES_PATH", None)
    os.environ["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
    # the temporary server needs more than Prefect's default 20 s on a loaded 2-core CI box
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")
    # registered before Prefect's own exit hooks, so it runs after its temporary server stops
    atexit.register(shutil.rmtree, home, ignore_errors=True)


def pytest_unconfigure(config: pytest.Config) -> None:
    # Prefect stops its temporary server at interpreter exit and logs that through a
    # console handler bound to pytest's (by then closed) capture stream: stay quiet.
    logging.raiseExceptions = False


@pytest.fixture(scope="session")
def s3_bucket() -> Iterator[str]:
    """A bucket on a local S3-compatible server (moto's, in this process, on a free port)
    for the object-storage store tests: ``s3://<bucket>``. The endpoint and throw-away
    credentials go into the environment, where s3fs (and the processes and commands the
    tests start) read them."""
    pytest.importorskip("s3fs")
    server_mod = pytest.importorskip("moto.server")
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line per request otherwise
    server = server_mod.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    os.environ.update(AWS_ACCESS_KEY_ID="testing", AWS_SECRET_ACCESS_KEY="testing",
                      AWS_DEFAULT_REGION="us-east-1", AWS_ENDPOINT_URL=f"http://{host}:{port}")
    import fsspec

    fsspec.filesystem("s3", use_listings_cache=False, skip_instance_cache=True).mkdir(
        "egoengine-test")
    yield "s3://egoengine-test"
    server.stop()


@pytest.fixture(scope="session")
def convert_flow_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset store (= its work folder, artifacts under ``<store>/artifacts``) made by the
    convert flow (``flows.convert.convert``, real Prefect, ephemeral server) from two tiny
    synthetic mustard episodes (seeds 0 and 1, 96x72, 5.7 s, object poses given; Replay,
    OpenCV inpainting, no previews). Made once per session for the tests that consume a
    converted store (training, evaluation, the ablation's sources); treat it as read-only
    (copy it before changing anything)."""
    from engine.config import SynthConfig
    from engine.synth.generate import synthesize
    from flows.convert import ConvertParams, convert

    tiny = SynthConfig(width=96, height=72, preview=False, write_stereo=False,
                       write_object_poses=True)
    root = tmp_path_factory.mktemp("convert_flow_store")
    videos = []
    for seed in (0, 1):
        synthesize("mustard", seed, root / f"mustard_{seed}", tiny, seconds=5.7)
        videos.append(str(root / f"mustard_{seed}"))
    params = ConvertParams(videos=videos, store=str(root / "store"), retries=0,
                           overrides=["solve.mode=replay", "solve.preview=false",
                                      "retarget.overlay_video=false", "visual.preview=false",
                                      "visual.measure=false", "visual.inpainter=opencv"])
    rows = convert(params, return_state=True).result(raise_on_failure=False)
    assert isinstance(rows, list) and [r["status"] for r in rows] == ["ok", "ok"], rows
    return root / "store"
