# Two entry points, each doing all of its own set-up on a fresh machine:
#   make run   - simulate the mini sequence and run the DVC pipeline on it
#   make test  - lint and run the test suite
SHELL := /bin/bash
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.octosense-installed
DEBIAN_PACKAGES := libusb-1.0-0

.PHONY: run test lint setup sysdeps clean

# dvc runs the stage commands (`octo ...`) through the shell: put the virtualenv first on PATH.
run: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/dvc repro

test: setup lint
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check .

setup: sysdeps $(STAMP)

# open3d needs libusb at import time. As root we install it; otherwise we say what to install.
sysdeps:
	@if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian packages: $(DEBIAN_PACKAGES)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(DEBIAN_PACKAGES) >/dev/null; \
	  else \
	    echo "missing Debian packages: $(DEBIAN_PACKAGES). Run: sudo apt-get install -y $(DEBIAN_PACKAGES)"; \
	    exit 1; \
	  fi; \
	fi

# torch first, pinned, so pip takes the local CPU wheel; then the project with every transitive version pinned
# by constraints.txt; then ouster-sdk without its stale pins (see pyproject.toml).
$(STAMP): pyproject.toml constraints.txt
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) (Python 3.11) on PATH"; exit 1; }
	[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -c constraints.txt -e '.[dev]'
	$(PY) -m pip install -q --no-deps ouster-sdk==1.0.1
	touch $(STAMP)


clean:
	rm -rf $(VENV) data .pytest_cache .ruff_cache
