# EgoEngine developer entry points. `make demo` and `make test` bootstrap $(VENV) when missing.

VENV ?= .venv
PYTHON ?= python3
# Installed before the package: a bare `torch` requirement would pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
DEMO_OUT ?= demo_out/mustard_seed0
DEMO_STORE ?= demo_out/store
# 320 x 240 keeps the demo to a few minutes on a laptop CPU (synth default: 640 x 480)
DEMO_SIZE ?= synth.width=320 synth.height=240
STAMP := $(VENV)/.egoengine-installed

# Offscreen MuJoCo rendering (CPU llvmpipe here, the GPU on a CUDA worker).
MUJOCO_GL ?= egl
PYOPENGL_PLATFORM ?= egl
export MUJOCO_GL PYOPENGL_PLATFORM

.PHONY: bootstrap egl chromium demo test test-fast bench-synth server worker deploy clean clean-venv

# Re-runs when pyproject.toml changes (the stamp lives inside the venv, so a deleted venv
# is rebuilt too).
$(STAMP): pyproject.toml
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --upgrade pip
	$(VENV)/bin/python -m pip install '$(TORCH_SPEC)'
	$(VENV)/bin/python -m pip install -e '.[test]'
	@touch $@

bootstrap: egl $(STAMP)

# Debian's chromium for the browser tests (tests/test_ui.py, driven by Playwright): installed
# with apt-get when running as root, else the tests are skipped with a note.
chromium:
	@if ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "chromium missing: installing Debian's chromium for the UI tests"; \
	    apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium; \
	  else \
	    echo "chromium missing: tests/test_ui.py will be skipped (sudo apt-get install chromium)"; \
	  fi; \
	fi

# EGL for offscreen rendering: installed with apt-get when running as root, else explained.
egl:
	@if ! { ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null; } | grep -q libEGL.so.1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "libEGL.so.1 missing: installing Debian's libegl1 libgl1"; \
	    apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1; \
	  else \
	    echo "libEGL.so.1 missing: rendering needs it; install Debian's libegl1 and libgl1" \
	         "(sudo apt-get install libegl1 libgl1)"; \
	  fi; \
	fi

demo: bootstrap
	$(VENV)/bin/egoengine synth --task mustard --seed 0 --out $(DEMO_OUT) $(DEMO_SIZE)
	$(VENV)/bin/egoengine convert $(DEMO_OUT) --store $(DEMO_STORE)
	@echo
	@echo "Episode written to $(DEMO_OUT) (check it: $(VENV)/bin/egoengine validate $(DEMO_OUT))"
	@echo "Synthetic preview (contact sheet and side-by-side video):"
	@ls -1 $(DEMO_OUT)/preview/* 2>/dev/null | sed 's/^/  /' | grep . \
	  || echo "  (no preview written; synth.preview=false?)"
	@echo "Converted through every stage into the dataset store $(DEMO_STORE):"
	@$(VENV)/bin/egoengine store info $(DEMO_STORE)
	@$(VENV)/bin/egoengine report $(DEMO_STORE)

# two pytest workers (pytest-xdist), one test file each at a time (--dist loadfile keeps a
# module's fixtures in one process): much of the suite waits on Prefect servers, browsers
# and subprocesses, so two workers on a 2-core machine finish well before one (timings:
# docs/development.md)
test: bootstrap chromium
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadfile --durations=15

test-fast: bootstrap
	$(VENV)/bin/python -m pytest -q -n 2 --dist loadfile -m "not slow"

bench-synth: bootstrap
	@mkdir -p benchmarks/results
	$(VENV)/bin/python benchmarks/synth_quality.py --seeds 20 --json benchmarks/results/synth_quality.json

# Outputs and caches; the venv stays (see clean-venv).
clean:
	rm -rf demo_out out .pytest_cache
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

clean-venv:
	rm -rf $(VENV)

# ---- a local deployment: `make server`, `make worker`, `make deploy` (docs/user_guide.md)
PREFECT_PORT ?= 4200
PREFECT_SERVER_HOME ?= $(CURDIR)/.prefect-server
POOL ?= egoengine-process
API := http://127.0.0.1:$(PREFECT_PORT)/api

server: bootstrap
	PREFECT_HOME=$(PREFECT_SERVER_HOME) PREFECT_SERVER_ANALYTICS_ENABLED=false \
	  $(VENV)/bin/prefect server start --host 127.0.0.1 --port $(PREFECT_PORT)

worker: bootstrap
	PREFECT_API_URL=$(API) $(VENV)/bin/prefect work-pool inspect $(POOL) >/dev/null 2>&1 || \
	  PREFECT_API_URL=$(API) $(VENV)/bin/prefect work-pool create $(POOL) --type process
	PREFECT_API_URL=$(API) EGOENGINE_ROOT=$(CURDIR) $(VENV)/bin/prefect worker start --pool $(POOL)

deploy: bootstrap
	PREFECT_API_URL=$(API) EGOENGINE_ROOT=$(CURDIR) $(VENV)/bin/prefect --no-prompt deploy --all
