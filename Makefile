# Two entry points for a fresh machine with Python 3.11 (see README):
#   make run   - set up .venv if needed, install Kin, run the main experiment through the node graph
#                (replacing results/quick: --force)
#   make test  - same set-up, then the whole test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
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
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/kin bench

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
