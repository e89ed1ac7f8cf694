# Two commands do all set-up on a fresh machine:
#   make demo   create/reuse .venv, install, run the main job on the embedded spot mesh
#   make test   same environment, run the whole test suite
#   make benchmarks   regenerate benchmarks/results/ (see docs/benchmarks.md)
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
OUT    ?= out/demo

.PHONY: demo test install benchmarks clean browser

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build on this machine's disk; an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test,xatlas,distributed]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/neuralatlas demo -o $(OUT)

test: $(STAMP) browser
	$(PY) -m pytest -q

# Regenerate every table in benchmarks/results/ (hours on 2 cores; resumable: finished cells are kept,
# rerun to continue). One or some: make benchmarks BENCH="fit implicit". Fresh: ARGS="-- --fresh".
BENCH ?=
benchmarks: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m benchmarks run $(BENCH) $(ARGS)

# Headless Chromium for tests/viz/test_browser.py (Debian packages; installed once, as root).
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	  else echo "chromium/chromium-driver missing and not root: the browser test will be skipped"; fi; \
	fi

clean:
	rm -rf out .pytest_cache .hypothesis
