# Fresh-machine entry points (Python 3.11, pip and gcc are all they need).
#
# `make demo` and `make test` install exactly the tested versions: the lock files in
# requirements/ pin every package (hashes included) for Python 3.11 on Linux x86-64 and aarch64;
# the ranges in pyproject.toml are for people who use cmpc as a library. `make lock` refreshes
# the locks from PyPI; `make test-latest` and `make test-floor` run the suite on the newest
# versions the ranges allow and on their lower bounds.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= out/reproduce

ARCH := $(shell uname -m)
LOCK_DIR := requirements
TEST_LOCK := $(LOCK_DIR)/test-py311-linux-$(ARCH).txt
DEMO_LOCK := $(LOCK_DIR)/demo-py311-linux-$(ARCH).txt
LOCK_ARCHES := x86_64 aarch64
UV_VERSION := 0.13.15
# `make lock` leaves the versions the locks already pin unless asked: `make lock UPGRADE=1`.
UPGRADE ?=
UV_COMPILE := UV_NO_CONFIG=1 $(BIN)/uv pip compile --quiet --python-version 3.11 \
	--only-binary :all: --generate-hashes --custom-compile-command "make lock"

.PHONY: setup setup-test demo test test-fast test-latest test-floor lock clean debian-test-tools

# Debian tools some tests use: headless Chromium and its driver (report.html in a real browser)
# and ffmpeg (MP4 animations). As root with apt-get, `make test` installs the missing ones (a
# second run checks `command -v` and costs nothing); elsewhere it prints a note and those tests skip.
DEBIAN_TEST_TOOLS := chromium:chromium chromedriver:chromium-driver ffmpeg:ffmpeg ffprobe:ffmpeg

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Install a lock (every package pinned and hashed, nothing else), then cmpc itself without
# dependencies and without build isolation (it builds with the locked setuptools).
define install_lock
	@test -f $(1) || { echo "no lock for $(ARCH) Linux in $(LOCK_DIR)/ (have: $(LOCK_ARCHES))" >&2; exit 2; }
	@$(BIN)/python -c 'import sys; v = sys.version_info[:2]; v == (3, 11) or print(f"warning: the lock was tested on Python 3.11, this is {v[0]}.{v[1]}", file=sys.stderr)'
	$(BIN)/python -m pip install --quiet --no-deps --require-hashes -r $(1)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
endef

setup: $(BIN)/python
	$(call install_lock,$(DEMO_LOCK))

setup-test: $(BIN)/python
	$(call install_lock,$(TEST_LOCK))

debian-test-tools:
	@missing=""; for pair in $(DEBIAN_TEST_TOOLS); do \
		command -v $${pair%%:*} >/dev/null 2>&1 || missing="$$missing $${pair#*:}"; \
	done; \
	missing=$$(printf '%s\n' $$missing | sort -u | xargs); \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian test tools: $$missing"; \
		DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing >/dev/null \
		|| echo "note: apt-get could not install $$missing; the browser and MP4 tests will skip"; \
	else \
		echo "note: missing $$missing (needs root and apt-get to install); the browser and MP4 tests will skip"; \
	fi

# The main job: the paper's four experiments, figures and report.
demo: setup
	$(BIN)/cmpc reproduce --out $(OUT) --force

# The whole suite, slow closed-loop and browser tests included (what CI runs), one pytest-xdist
# worker per core. A module whose tests share a module fixture runs on one worker (the fixture
# runs once), the other tests one at a time; slow modules are queued first (tests/conftest.py).
test: setup-test debian-test-tools
	$(BIN)/python -m pytest -q -n auto --dist loadgroup --no-loadscope-reorder

# Everything but the slow closed-loop tests (for iterating).
test-fast: setup-test
	$(BIN)/python -m pytest -q -n auto --dist loadgroup --no-loadscope-reorder -m "not slow"

# Refresh the locks from PyPI (wheels only, for both architectures). The demo lock is the test
# lock's subset that the plain install needs, at the same versions.
lock: $(BIN)/python
	$(BIN)/python -m pip install --quiet --isolated --disable-pip-version-check uv==$(UV_VERSION)
	@set -e; for arch in $(LOCK_ARCHES); do \
		plat=$$arch-manylinux_2_28; test_lock=$(LOCK_DIR)/test-py311-linux-$$arch.txt; \
		$(UV_COMPILE) $(if $(UPGRADE),--upgrade) --python-platform $$plat --extra test \
			pyproject.toml $(LOCK_DIR)/build.in -o $$test_lock; \
		grep -E '^[A-Za-z0-9_.-]+==' $$test_lock | sed 's/ *\\$$//' > $(LOCK_DIR)/.pins.tmp; \
		$(UV_COMPILE) --no-annotate --python-platform $$plat -c $(LOCK_DIR)/.pins.tmp \
			pyproject.toml $(LOCK_DIR)/build.in -o $(LOCK_DIR)/demo-py311-linux-$$arch.txt; \
		rm -f $(LOCK_DIR)/.pins.tmp; echo "$$arch: $$(grep -cE '^[A-Za-z0-9_.-]+==' $$test_lock) packages"; \
	done

# Newest versions the ranges in pyproject.toml allow, from PyPI, ignoring the locks.
test-latest:
	$(call range_test,.venv-latest,highest)

# The lower bounds of the direct dependencies (their dependencies at the newest that fit).
test-floor:
	$(call range_test,.venv-floor,lowest-direct)

# $(1): venv, $(2): uv resolution. A fresh venv each time; prints what it tested, then the suite.
define range_test
	rm -rf $(1)
	$(PYTHON) -m venv $(1)
	$(1)/bin/python -m pip install --quiet --isolated --disable-pip-version-check uv==$(UV_VERSION)
	UV_NO_CONFIG=1 $(1)/bin/uv pip install --quiet --python $(1)/bin/python \
		--resolution $(2) -e ".[test]"
	@echo "== $(2) versions tested (Python $$($(1)/bin/python -c 'import platform; print(platform.python_version())'), $(ARCH)):"
	@UV_NO_CONFIG=1 $(1)/bin/uv pip freeze --python $(1)/bin/python --exclude-editable
	$(1)/bin/python -m pytest -q -p no:cacheprovider
endef

clean:
	rm -rf $(VENV) .venv-latest .venv-floor build *.egg-info src/*.egg-info .pytest_cache
