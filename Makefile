# Two commands set up everything: `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CHROMIUM := /usr/bin/chromium

.PHONY: run test lint typecheck bench browser clean kernels lock container-smoke screenshots

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The plant's kernels, compiled ahead of time once per source change (sim/plant/aot.py);
# done here so no test or first tick pays for it. Importing sim.plant compiles nothing.
kernels: $(STAMP)
	$(BIN)/python -c "from sim.plant import bind; print('plant kernel:', bind().backend)"

# Browser tests drive Debian's Chromium; install it when missing and we may (root).
browser:
	@if [ ! -x $(CHROMIUM) ]; then \
	  if [ "$$(id -u)" = "0" ]; then \
	    echo "installing Debian's chromium for the browser tests"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "chromium missing and not root: browser tests will skip (CI requires them)"; fi; \
	fi

run: $(STAMP) kernels
	$(BIN)/microstage serve

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy

# Two workers (pytest-xdist) for all but the browser tests, each test module on one so its
# module fixtures (a live console) stay whole; then the browser tests in one process with
# one browser (Playwright's sync driver holds an event loop in its thread for the whole
# session, which asyncio.run in a later test of the same worker cannot share).
# `$(BIN)/pytest` alone runs everything in one process.
TEST_JOBS ?= 2
test: $(STAMP) browser lint typecheck kernels
	$(BIN)/pytest -n $(TEST_JOBS) --dist loadscope -m "not browser"
	$(BIN)/pytest -m browser

# The browser tests again, saving a picture of the page at each of their moments into
# artifacts/screenshots/ (docs/console.png is one of them); `make test` takes none.
screenshots: $(STAMP) browser kernels
	MICROSTAGE_SCREENSHOTS=1 $(BIN)/pytest tests/web -m browser

bench: $(STAMP)
	for f in bench/bench_*.py; do $(BIN)/python $$f || exit 1; done

# The image's pinned, hashed dependencies (Dockerfile). Resolved from pyproject against the
# default index only: a machine's own pip configuration (local mirrors, find-links) stays out.
# Keeps the current pins where they still fit; `make lock UPGRADE=--upgrade` takes the newest.
LOCK := PIP_CONFIG_FILE=/dev/null PIP_FIND_LINKS= $(BIN)/pip-compile --quiet --generate-hashes \
	--strip-extras --allow-unsafe --no-emit-index-url --no-emit-find-links $(UPGRADE)
# kernel.lock is runtime.lock (held to its pins) plus what compiles the plant kernel in the
# image's kernel stage (the `kernel` extra: numba, llvmlite, setuptools).
lock: $(STAMP)
	$(LOCK) -o requirements/runtime.lock pyproject.toml
	$(LOCK) --extra kernel -c requirements/runtime.lock -o requirements/kernel.lock pyproject.toml
	$(LOCK) --build-deps-for=wheel --only-build-deps -o requirements/build.lock pyproject.toml

# Build the image with buildah and run it and compose.yaml under podman (minutes; root;
# Debian's buildah podman runc debootstrap). Not part of `make test`.
container-smoke:
	scripts/container-smoke.sh

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis
