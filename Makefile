# Two entry points for a fresh machine with Python 3.11 (see README):
#   make run   - set up .venv if needed, install Kin, run the main experiment through the node graph
#                (replacing results/quick: --force)
#   make test  - same set-up, then the whole test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
# Test processes side by side (pytest-xdist). Two suit this project's 2-core machine: the
# graph tests wait on round trips and discovery, so two share the cores well; more would
# make the timing-bound fault tests compete for them. `make test TEST_WORKERS=4` on a bigger one.
TEST_WORKERS ?= 2
VENV   := .venv
STAMP  := $(VENV)/.installed

.PHONY: run test setup bench clean

setup: $(STAMP)

# Re-install only when the project's dependencies change.
$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/kin run configs/experiments/quick.yaml --out results/quick --force

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS)

bench: $(STAMP)
	$(VENV)/bin/kin bench

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
