# Two entry points, each doing all of its own set-up on a fresh machine:
#   make run   - simulate the mini sequence and run the DVC pipeline on it (ends by printing the report's path)
#   make test  - lint and run the whole test suite (what CI runs)
# and, for faster feedback while working:
#   make test-fast - lint and the tests that need no long simulated recording (pytest -m "not slow")
SHELL := /bin/bash
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.octosense-installed
DEBIAN_PACKAGES := libusb-1.0-0

.PHONY: run test test-fast lint setup sysdeps clean

# dvc runs the stage commands (`octo ...`) through the shell: put the virtualenv first on PATH. dvc.yaml is
# generated from the registry and params.yaml (`octo dvc-yaml`): regenerated first, so an edited sequence list runs.
run: setup
	$(VENV)/bin/octo dvc-yaml
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/dvc repro
	@echo "report: $(CURDIR)/data/mini/report/report.html"

test: setup lint browser
	$(PY) -m pytest

test-fast: setup lint browser
	$(PY) -m pytest -m "not slow"

# ruff, mypy and the import-layering contracts of pyproject.toml ([tool.importlinter]).
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy app pipeline stages schemas models
	$(VENV)/bin/lint-imports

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

# --- report browser test (stages/report, tests/stages/report/test_report_browser.py) -------------------------------
# The test opens the report page in Debian's Chromium, driven by the `playwright` package of the dev extras (never
# `playwright install`: nothing is downloaded outside the package registries). As root we install it; otherwise
# we say how, and the test skips (it fails instead under CI, which runs as root). `make run` does not need it.
BROWSER_PACKAGES := chromium
CHROMIUM := /usr/bin/chromium
.PHONY: browser
browser:
	@if [ ! -x $(CHROMIUM) ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian packages: $(BROWSER_PACKAGES)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(BROWSER_PACKAGES) >/dev/null; \
	  else \
	    echo "missing $(CHROMIUM): the report's browser test will skip. Run: sudo apt-get install -y $(BROWSER_PACKAGES)"; \
	  fi; \
	fi
# --- end of the report browser block -------------------------------------------------------------------------------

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
