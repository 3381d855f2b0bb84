# The README's two commands: `make demo` and `make test`. Each sets up .venv from the
# registries (and Debian's GL libraries for headless rendering when they are missing).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
CORES  ?= 2
# EGL + Mesa for the renderer; Node.js for the preview's viewer bundle and the glTF validator
# (web/); Chromium for the preview's browser test
DEBIAN_PKGS := libegl1 libegl-mesa0 libgl1-mesa-dri nodejs chromium

.PHONY: demo test lint install sysdeps web bundle bench clean-results slurm-test

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip 'setuptools>=70.1'
	$(BIN)/python -m pip install -q -e '.[dev,video]'
	$(BIN)/python -m pip install -q --no-deps mediapipe==0.10.14
	touch $@

install: $(BIN)/.installed sysdeps web

# The preview's viewer tooling (three.js + GLTFLoader, esbuild) and the Khronos glTF validator,
# from the lockfile. The bundle itself, animepipe/preview/viewer.min.js, is committed (so that
# `pip install .` needs no Node); `make bundle` rebuilds it after a change to web/, and
# tests/preview checks that the committed one equals a fresh build.
web: web/node_modules/.installed
web/node_modules/.installed: web/package.json web/package-lock.json | sysdeps
	@command -v npm >/dev/null || { echo "npm not found: the preview bundle and glTF validator need Node.js"; exit 1; }
	cd web && npm ci --no-audit --no-fund --loglevel=error
	touch $@

bundle: web
	node web/build.mjs

# Debian packages (DEBIAN_PKGS); installed only when missing.
sysdeps:
	@missing=""; for p in $(DEBIAN_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

demo: install
	$(BIN)/snakemake --cores $(CORES)

lint: install
	$(BIN)/ruff check animepipe tests
	$(BIN)/snakemake --lint

# The SLURM test needs root (Debian packages + daemons); elsewhere it skips with the reason.
test: lint
	@if [ "$$(id -u)" = 0 ]; then tests/slurm/cluster.sh install && tests/slurm/cluster.sh start \
	  || echo "SLURM could not be started: the cluster test will skip"; fi
	$(BIN)/python -m pytest -q --durations=15; rc=$$?; \
	  [ "$$(id -u)" = 0 ] && tests/slurm/cluster.sh stop; exit $$rc

slurm-test: install
	tests/slurm/cluster.sh install && tests/slurm/cluster.sh start
	$(BIN)/python -m pytest -q tests/test_workflow.py; rc=$$?; tests/slurm/cluster.sh stop; exit $$rc

bench: install
	@for b in $$($(BIN)/animepipe bench --help >/dev/null; $(BIN)/python -c "from animepipe.commands.bench import _names; print(' '.join(_names()))"); do \
	  echo "== $$b"; $(BIN)/animepipe bench $$b | tail -1; done

clean-results:
	rm -rf results logs benchmarks .snakemake
