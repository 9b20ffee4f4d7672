# checkerpose — every set-up step lives here; `make demo` and `make test` work on a fresh machine
# with nothing but python3 (>= 3.11). Both are idempotent: the virtual environment is made once and
# re-installed only when pyproject.toml changes.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.checkerpose-installed

.PHONY: demo test bench install clean check-python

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

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/checkerpose montecarlo --preset horn1999 --trials 10000

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/bench_estimators.py
	$(BIN)/python bench/paper_differences.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
