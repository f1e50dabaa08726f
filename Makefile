# Two commands for a new user (see README):
#   make scan     the main job: a closed-loop scan of volunteer 13 (VOLUNTEER=N to change)
#   make test     ruff + the test suite
# Each creates .venv and installs the package with constraints.txt the first time, and
# reinstalls only when pyproject.toml or constraints.txt changed.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
VOLUNTEER ?= 13
export DRAKE_ALLOW_NETWORK := lcm:meshcat

.PHONY: install test lint scan clean

install: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c constraints.txt -e '.[dev,cluster]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint
	$(VENV)/bin/python -m pytest

scan: $(STAMP)
	$(VENV)/bin/python sims/run_scan.py --volunteer $(VOLUNTEER) $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
