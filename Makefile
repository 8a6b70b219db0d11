# The kit's two commands: `make reproduce` and `make test` (see README.md).
PYTHON ?= python3
VENV   ?= .venv
BUDGET ?= quick
SEED   ?= 0
# Dask cluster for notebooks 01-03: empty (none), local, or tcp://HOST:8786 (README)
SCHEDULER ?=
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: reproduce test lab venv clean-results browser

venv: $(STAMP)

# (Re)install when the pinned dependencies change. torch is installed first and
# by exact version so pip takes the CPU build on this disk, never a CUDA build.
$(STAMP): pyproject.toml
	@echo "== creating $(VENV) and installing the pinned dependencies"
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade "pip>=24" "setuptools>=68"
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

reproduce: $(STAMP)
	@echo "== executing notebooks at budget=$(BUDGET), seed=$(SEED)$(if $(SCHEDULER), on Dask $(SCHEDULER),)"
	$(PY) -m thesis_lib reproduce --budget $(BUDGET) --seed $(SEED)$(if $(SCHEDULER), --scheduler $(SCHEDULER),)

# The suite runs on PYTEST_WORKERS processes (pytest-xdist; `auto` = one per core).
# DISPATCH=default|avx2|avx512 runs it as a CPU of that level would (thesis_lib.common.cpu).
PYTEST_WORKERS ?= auto
DISPATCH ?=

# pytest exits 5 when it collects nothing; an empty suite proves nothing, so
# that is reported by name and fails, and every other non-zero code fails as is.
test: $(STAMP)
	@echo "== running the test suite (includes every notebook at the quick budget)$(if $(DISPATCH), at the $(DISPATCH) dispatch level,)"
	@$(if $(DISPATCH),$(PY) -m thesis_lib.common.cpu $(DISPATCH) --) $(PY) -m pytest -n $(PYTEST_WORKERS) --maxschedchunk 1 $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: the suite is empty or mis-configured" >&2; fi; \
	exit $$rc

# JupyterLab refuses to run as root without --allow-root (containers, CI machines).
LAB_ROOT_FLAG = $(if $(filter 0,$(shell id -u)),--allow-root,)

# Rooted at the kit, so notebooks/, their solutions and the executed copies in results/
# are all one click away; it opens at notebook 00.
lab: $(STAMP)
	$(VENV)/bin/jupyter lab --ServerApp.root_dir=. --ServerApp.ip=127.0.0.1 \
		--LabApp.default_url=/lab/tree/notebooks/00_environments.ipynb $(LAB_ROOT_FLAG) $(LAB_ARGS)

clean-results:
	rm -rf results

# The real TORCS 1.3.7 as an SCR server (environment/torcs/README.md): Debian's packages
# (the apt step needs root; a non-root user runs `sudo environment/torcs/install.sh --system`
# once, then `make torcs`), the kit's robot and pixel hook, and the user-level folders in
# $$THESIS_KIT_TORCS_HOME (default ~/.cache/thesis-kit/torcs). Idempotent.
.PHONY: torcs
torcs:
	PYTHON=$(PYTHON) bash environment/torcs/install.sh

# Headless Chromium (Debian's `chromium`), with which tests/test_pages.py and the quick-run
# test of tests/test_notebooks.py render the executed pages and REPORT.html offline and check
# that every equation shows as MathML. The apt step needs root; a non-root user runs
# `sudo apt-get update && sudo apt-get install -y chromium` once. Idempotent.
browser:
	@if [ -x /usr/bin/chromium ]; then \
		echo "== chromium is installed: /usr/bin/chromium"; \
	else \
		echo "== installing Debian's chromium (apt, needs root)"; \
		apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; \
	fi
