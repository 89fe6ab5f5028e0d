# Set-up is part of every target: a fresh clone needs only Python 3.11 and `make run` / `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup run test test-slow clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

setup: $(STAMP)

# The paper's CartPole experiment for DAQN; extra Hydra overrides go in ARGS="...".
run: setup
	$(BIN)/python run.py $(ARGS)

# The fast suite (CI runs exactly this); paper-scale checks are marked slow.
test: setup
	$(BIN)/python -m pytest -q $(ARGS)

test-slow: setup
	$(BIN)/python -m pytest -q -m slow $(ARGS)

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache
