# make demo: create .venv (when missing), install, run the quickstart manifest.
# make test: create .venv (when missing), install, run the test suite.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.pkda-installed
MENAGERIE_ROOT ?= $(abspath ../shared/menagerie)
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
export MENAGERIE_ROOT
export MUJOCO_GL ?= egl

.PHONY: demo test lint ffmpeg bytecode bench-retarget clean

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

# torchcodec (LeRobot's video decoder) needs FFmpeg's shared libraries.
ffmpeg:
	@command -v ffmpeg >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq ffmpeg >/dev/null; }

# The package's bytecode, written once: every worker process would otherwise compile the sources
# again where Python writes no bytecode itself (PYTHONDONTWRITEBYTECODE), about 0.7 s each.
bytecode: $(STAMP)
	@$(PY) -m compileall -q pkda_datagen

demo: $(STAMP) ffmpeg bytecode
	$(VENV)/bin/pkda-datagen manifests/quickstart.yaml

lint: $(STAMP)
	$(PY) -m ruff check pkda_datagen tools tests
	$(PY) -m ruff format --check pkda_datagen tools tests
	$(PY) -m mypy

test: $(STAMP) ffmpeg lint bytecode
	HF_HUB_OFFLINE=1 $(PY) -m pytest -q

bench-retarget: $(STAMP)
	$(PY) tools/bench_retarget.py

clean:
	rm -rf out pkda_out .pytest_cache
