# Fresh-machine entry points (Python >= 3.11, pip and gcc are all they need).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out/reproduce

.PHONY: setup setup-test demo test test-fast clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .

setup-test: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test]"

# The main job: the paper's four experiments, figures and report.
demo: setup
	$(BIN)/cmpc reproduce --out $(OUT) --force

# The whole suite, slow closed-loop tests included.
test: setup-test
	$(BIN)/python -m pytest -q

# Everything but the slow closed-loop tests (for iterating).
test-fast: setup-test
	$(BIN)/python -m pytest -q -m "not slow"

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .pytest_cache
