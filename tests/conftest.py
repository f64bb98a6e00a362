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
