# handtrack: two commands on a fresh machine -- `make demo` and `make test`.
# Both run `make setup` first: system packages (apt-get, as root), .venv, the package with its test extras.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
HT := $(VENV)/bin/handtrack
# OSMesa (default backend): libosmesa6. EGL on Mesa's llvmpipe (second backend): libegl1 libegl-mesa0
# libgl1-mesa-dri. pyrender imports pyglet, which loads libGL.so.1 and libXrender.so.1 even headless:
# libgl1 libxrender1 (pulls libx11-6). python3-venv is added when $(PYTHON) cannot make a venv.
APT_PACKAGES := libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libxrender1
# Headless Chromium: the report's browser tests (tests/test_browser.py) and the demo's screenshot of the report.
# Installed by `make system` when missing, but its failure does not stop setup: those tests then skip with the
# reason and the demo takes no screenshot. `make BROWSER_PACKAGES= ...` leaves it out.
BROWSER_PACKAGES := chromium
STAMP := $(VENV)/.installed
OUT ?= out
PYTEST_ARGS ?=
export PIP_DISABLE_PIP_VERSION_CHECK := 1
export PIP_NO_INPUT := 1

.PHONY: setup system venv models test lint demo bench bench-accuracy bench-robust bench-batch example clean

setup: system $(STAMP) models

# The hand landmark network's model files (MediaPipe's, Apache 2.0), out of the pinned mediapipe wheel
# with `pip download --no-deps`, checksums checked; a no-op when they are already there. Where:
# $$HANDTRACK_MODEL_DIR, else ~/.cache/handtrack/models (`handtrack landmarks fetch --help`).
models: $(STAMP)
	@$(HT) -q landmarks fetch

venv: $(STAMP)

# Installs missing system packages with apt-get when root; otherwise prints the exact line and stops.
# Idempotent: dpkg is asked first, nothing is installed twice.
system:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if ! command -v $(PYTHON) >/dev/null 2>&1; then missing="$$missing python3 python3-venv"; \
	elif ! $(PYTHON) -c 'import ensurepip, venv' >/dev/null 2>&1; then missing="$$missing python3-venv"; fi; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing system packages:$$missing"; \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	  else \
	    echo "missing system packages; run as root:"; \
	    echo "  sudo apt-get install -y --no-install-recommends$$missing"; exit 1; \
	  fi; \
	fi; \
	browser=""; for p in $(BROWSER_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || browser="$$browser $$p"; \
	done; \
	if [ -n "$$browser" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing the browser for the report tests and the demo's screenshot:$$browser"; \
	    { DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$browser; } || \
	      echo "could not install$$browser: the browser tests will skip and the demo takes no screenshot"; \
	  else \
	    echo "no$$browser (the browser tests will skip); to install it as root:"; \
	    echo "  sudo apt-get install -y --no-install-recommends$$browser"; \
	  fi; \
	fi; \
	$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
	  { echo "handtrack needs Python >= 3.11; $(PYTHON) is $$($(PYTHON) -V 2>&1) (make PYTHON=python3.11 ...)"; exit 1; }

# The venv is (re)made only when missing or broken; the package is reinstalled when pyproject.toml changes.
$(STAMP): pyproject.toml | system
	@$(PY) -c 'import sys' >/dev/null 2>&1 || { echo "creating $(VENV)"; $(PYTHON) -m venv --clear $(VENV); }
	@$(PY) -m pip --version >/dev/null 2>&1 || $(PY) -m ensurepip --upgrade
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# The whole suite on both cores; tests sharing a GL resource are grouped (xdist_group, --dist loadgroup).
test: setup
	$(PY) -m pytest -q -n 2 --dist loadgroup $(PYTEST_ARGS)

# Static checks (ruff: pyflakes, pycodestyle, import order, bugbear; configured in pyproject.toml).
lint: setup
	$(VENV)/bin/ruff check handtrack_cli tests

# Track the bundled example session, render the overlay, evaluate, write the report: all into $(OUT)/.
demo: setup
	bash examples/demo.sh $(HT) $(OUT)

bench: setup
	$(HT) bench all --markdown docs/benchmarks.md

bench-accuracy: setup
	$(HT) bench accuracy --markdown docs/benchmarks.md --plot docs/accuracy_vs_budget.png

# The robust suite (random hands, random scenes; about an hour on 2 cores): the baseline of issues 15 and 16.
bench-robust: setup
	$(HT) bench accuracy --suite robust --markdown docs/benchmarks.md --plot docs/robust_accuracy.png \
		--worst 2 out/robust_worst

# handtrack batch's throughput: 6 sessions serially, with 2 and 4 local processes, on a dask scheduler with 2 workers.
bench-batch: setup
	$(HT) bench batch --repeats 2 --markdown docs/benchmarks.md

# Regenerates the bundled example session (repo code only; never hand-edited).
example: setup
	bash examples/make_example.sh $(HT)

# Build and run outputs only; the venv stays (rm -rf $(VENV) to remove it).
clean:
	rm -rf $(OUT) .pytest_cache .hypothesis build dist *.egg-info
