# The commands the README names. Dependencies come from uv.lock (hashes checked):
# `make run` installs the runtime group only, `make test` adds the dev group.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# uv itself, pinned, in a directory of its own: a fresh machine needs only python3
# and PyPI. `make UV=uv run` uses one already on the PATH instead.
UV_VERSION ?= 0.13.15
UV_TOOL := .venv-uv
UV ?= $(UV_TOOL)/bin/uv
# Bootstrapped only when it is ours to make.
UV_DEP := $(filter $(UV_TOOL)/bin/uv,$(UV))
# uv uses the Python that runs make's recipes and never downloads one.
export UV_PYTHON ?= $(PYTHON)
export UV_PYTHON_DOWNLOADS ?= never
export UV_PROJECT_ENVIRONMENT := $(VENV)
# The browser tests/report drives (Debian's package; `make chromium` installs it).
CHROMIUM ?= /usr/bin/chromium

.PHONY: run test lint unit bench demo lock clean chromium

# The python3's own pip into a directory (seconds); a venv with pip in it where
# python3 has no usable pip (an externally managed one that refuses, say).
$(UV_TOOL)/bin/uv:
	$(PYTHON) -m pip install --quiet --disable-pip-version-check --target $(UV_TOOL) uv==$(UV_VERSION) \
	  || { rm -rf $(UV_TOOL) && $(PYTHON) -m venv $(UV_TOOL) \
	       && $(UV_TOOL)/bin/pip install --quiet --disable-pip-version-check uv==$(UV_VERSION); }

# What the service needs and nothing more: the runtime dependencies and the
# embedded servers. --inexact: a venv `make test` filled keeps its dev tools.
$(VENV)/.synced-runtime: pyproject.toml uv.lock | $(UV_DEP)
	$(UV) sync --frozen --no-dev --group embedded --inexact
	touch $@

# Runtime + dev group, exactly the lock (removes what the lock no longer holds).
$(VENV)/.synced-dev: pyproject.toml uv.lock | $(UV_DEP)
	$(UV) sync --frozen
	touch $@ $(VENV)/.synced-runtime

## The service: embedded PostgreSQL and Redis unless DATABASE_URL/REDIS_URL are set,
## migrations, the API on http://127.0.0.1:$${PORT:-8000} and a worker. Ctrl-C stops all.
run: $(VENV)/.synced-runtime
	$(BIN)/python -m devstack.run

# Bytecode caches in the checkout and its venv (both ignored by git), even where
# the environment sets PYTHONDONTWRITEBYTECODE: every process of a start (the
# runner, the API, the worker, the sandboxes; the suite's stacks) imports scipy,
# numba and FastAPI, seconds of CPU each when compiled from source every time.
run unit: export PYTHONDONTWRITEBYTECODE :=

## The whole suite: the lock, lint, types, then every test (what .ci/run calls).
test: lint unit

lint: $(VENV)/.synced-dev
	$(UV) lock --check
	$(BIN)/ruff check services api worker broker cli client devstack migrations tests benchmarks
	$(BIN)/ruff format --check services api worker broker cli client devstack migrations tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

unit: $(VENV)/.synced-dev $(CHROMIUM)
	$(BIN)/python -m pytest

## Debian's chromium: tests/report opens the report page in it (headless). Installed
## once, as root (or through sudo); a fresh machine's package lists are refreshed first.
chromium: $(CHROMIUM)
$(CHROMIUM):
	@as_root=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	install="$$as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium"; \
	$$install || { $$as_root apt-get update && $$install; }

## Benchmarks, outside the default suite.
bench: $(VENV)/.synced-dev
	$(BIN)/python benchmarks/bench_indicators.py
	$(BIN)/python benchmarks/bench_parse.py
	$(BIN)/python benchmarks/bench_analysis.py
	$(BIN)/python benchmarks/bench_analyse_ab.py
	$(BIN)/python benchmarks/bench_dtw.py
	$(BIN)/python benchmarks/bench_service.py
	$(BIN)/python benchmarks/bench_batch.py
	$(BIN)/python benchmarks/bench_cli.py

## Two synthetic rowing recordings, compared.
demo: $(VENV)/.synced-runtime
	mkdir -p data/demo
	$(BIN)/c3dsim synth data/demo/reference.c3d --strokes 10 --seed 1
	$(BIN)/c3dsim synth data/demo/candidate.c3d --strokes 10 --seed 2 --noise 2 --variability 0.05
	$(BIN)/c3dsim compare data/demo/reference.c3d data/demo/candidate.c3d

## Re-resolve uv.lock after changing pyproject.toml (other pins stay where they are;
## `make lock LOCK_ARGS=--upgrade` moves everything to the newest allowed).
lock: | $(UV_DEP)
	$(UV) lock $(LOCK_ARGS)

clean:
	rm -rf $(VENV) $(UV_TOOL) .pytest_cache .mypy_cache .ruff_cache
