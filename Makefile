# checkerpose — every set-up step lives here; `make demo` and `make test` work on a fresh machine
# with nothing but python3 (>= 3.11). Both are idempotent: the virtual environment is made once and
# re-installed only when pyproject.toml changes.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.checkerpose-installed
PEERS  := $(VENV)/.checkerpose-peers

# The tests run in TEST_WORKERS pytest-xdist processes, each test file in one (its module fixtures, e.g.
# renders, made once): most tests use one core, so two halve the wall time on 2 cores (`make test
# TEST_WORKERS=1` runs them in one process).
TEST_WORKERS ?= 2

.PHONY: demo test lint bench install peers clean check-python system-deps browser

# Dr.Jit's LLVM backend (Mitsuba's llvm_ad_* variants) needs libLLVM >= 16: drjit 1.5 aborts on
# Debian 12's default LLVM 15. As root on Debian we install libllvm19; elsewhere we say what to do.
# Without it checkerpose still renders with the slower scalar_rgb variant.
LLVM19 := $(firstword $(wildcard /usr/lib/*/libLLVM-19.so* /usr/lib/llvm-19/lib/libLLVM*.so*))

check-python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null || { \
	  echo "checkerpose needs Python >= 3.11; found: $$($(PYTHON) --version 2>&1 || echo none)."; \
	  echo "Install python3.11 or newer (e.g. 'apt-get install python3 python3-venv') or run 'make PYTHON=/path/to/python3.11'."; \
	  exit 1; }

$(BIN)/python: | check-python
	@$(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || { \
	  echo "Python's venv/ensurepip is missing: on Debian/Ubuntu run 'apt-get install python3-venv'."; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

system-deps:
ifeq ($(LLVM19),)
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && apt-cache policy libllvm19 2>/dev/null | grep -q Candidate; then \
	  echo "installing Debian's libllvm19 for Dr.Jit's LLVM backend"; \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null || \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null; } || \
	  echo "could not install libllvm19: rendering falls back to Mitsuba's scalar_rgb variant"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -qq >/dev/null 2>&1; \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null 2>&1 || \
	  echo "libllvm19 is not available from apt here: rendering falls back to scalar_rgb"; \
	else \
	  echo "note: no libLLVM >= 16 found. For fast rendering install LLVM 16-19 (Debian/Ubuntu: 'sudo apt-get install libllvm19')"; \
	  echo "      or set DRJIT_LIBLLVM_PATH to a libLLVM.so >= 16; meanwhile rendering uses scalar_rgb."; \
	fi
endif

# The report's test loads it in a real browser: Debian's chromium, installed here where missing.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's chromium for the report's browser test"; \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 || \
	    { apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
	    echo "could not install chromium: the report's browser test will fail; install it (apt-get install chromium)"; \
	  else \
	    echo "note: the report's browser test needs Chromium; install it (Debian/Ubuntu: sudo apt-get install chromium)"; \
	  fi; }

# After installing, compile the estimators' numba kernels once (about 15 s): numba caches them beside the
# sources, so no later process (a test, `checkerpose run`'s workers, a user's first call) compiles them.
$(STAMP): pyproject.toml | $(BIN)/python system-deps
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m checkerpose.estimate._warm_up
	@touch $(STAMP)

install: $(STAMP)

# The peers (PoseLib, pycolmap, libcbdetect, chess-corners): the optional extra `peers`. With it installed
# they are detectors and estimators by name (cbdetect, chess, poselib, poselib_ransac, pycolmap); `make bench`
# times them and `make test` tests them (their tests skip where the extra is missing).
$(PEERS): pyproject.toml $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,peers]'
	@touch $(PEERS)

peers: $(PEERS)

demo: $(STAMP)
	$(BIN)/checkerpose generate --preset small --count 12 --workers 2 --out out/demo
	$(BIN)/checkerpose run out/demo --workers 2 --force --out out/demo-results.csv
	$(BIN)/checkerpose montecarlo --preset horn1999 --trials 10000 --json out/montecarlo.json --force
	$(BIN)/checkerpose report out/demo-results.csv --montecarlo out/montecarlo.json --dataset out/demo \
	  --force --out out/report.html

# Style: ruff's linter and formatter (settings in pyproject.toml); `ruff format .` and `ruff check --fix .` mend most.
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: $(STAMP) $(PEERS) browser lint
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

bench: $(PEERS)
	$(BIN)/python bench/bench_estimators.py
	$(BIN)/python bench/paper_differences.py
	$(BIN)/python bench/bench_render.py
	$(BIN)/python bench/bench_e2e.py
	$(BIN)/python bench/bench_detect.py
	$(BIN)/python bench/bench_first_call.py
	$(BIN)/python bench/bench_robust.py
	$(BIN)/python bench/bench_peers.py
	$(BIN)/python bench/bench_charuco.py
	$(BIN)/python bench/bench_photometric.py --horn
	$(BIN)/python bench/information_map.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
