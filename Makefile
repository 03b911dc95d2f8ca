# The commands the README names. Everything installs into .venv from the lock file.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The browser tests/report drives (Debian's package; `make chromium` installs it).
CHROMIUM ?= /usr/bin/chromium

.PHONY: run test lint unit bench demo lock clean chromium

$(BIN)/.installed: pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $@

## The service: embedded PostgreSQL and Redis unless DATABASE_URL/REDIS_URL are set,
## migrations, the API on http://127.0.0.1:$${PORT:-8000} and a worker. Ctrl-C stops all.
run: $(BIN)/.installed
	$(BIN)/python -m devstack.run

## The whole suite: lint, types, then every test (what .ci/run calls).
test: lint unit

lint: $(BIN)/.installed
	$(BIN)/ruff check services api worker broker cli client devstack migrations tests benchmarks
	$(BIN)/ruff format --check services api worker broker cli client devstack migrations tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

unit: $(BIN)/.installed $(CHROMIUM)
	$(BIN)/python -m pytest

## Debian's chromium: tests/report opens the report page in it (headless). Installed
## once, as root (or through sudo); a fresh machine's package lists are refreshed first.
chromium: $(CHROMIUM)
$(CHROMIUM):
	@as_root=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	install="$$as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium"; \
	$$install || { $$as_root apt-get update && $$install; }

## Benchmarks, outside the default suite.
bench: $(BIN)/.installed
	$(BIN)/python benchmarks/bench_indicators.py
	$(BIN)/python benchmarks/bench_parse.py
	$(BIN)/python benchmarks/bench_analysis.py
	$(BIN)/python benchmarks/bench_dtw.py
	$(BIN)/python benchmarks/bench_service.py
	$(BIN)/python benchmarks/bench_batch.py

## Two synthetic rowing recordings, compared.
demo: $(BIN)/.installed
	mkdir -p data/demo
	$(BIN)/c3dsim synth data/demo/reference.c3d --strokes 10 --seed 1
	$(BIN)/c3dsim synth data/demo/candidate.c3d --strokes 10 --seed 2 --noise 2 --variability 0.05
	$(BIN)/c3dsim compare data/demo/reference.c3d data/demo/candidate.c3d

## Re-pin every dependency after changing pyproject.toml.
lock:
	rm -rf /tmp/c3dsim-lock && $(PYTHON) -m venv /tmp/c3dsim-lock
	/tmp/c3dsim-lock/bin/pip install --quiet -e '.[dev]'
	/tmp/c3dsim-lock/bin/pip freeze --exclude-editable | grep -v '^-e' > requirements.lock

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
