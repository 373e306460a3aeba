# Set-up and entry points. `make demo` and `make test` work from a fresh clone: they create
# .venv with a Python >= 3.12 found on this machine and install the package into it.
SHELL := /bin/bash
PYTHON ?= $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3 python3.13 \
	/usr/bin/python3.12; do command -v $$p >/dev/null 2>&1 && \
	$$p -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null && \
	{ command -v $$p; break; }; done)
VENV := .venv
PY := $(VENV)/bin/python
MPIEXEC := $(VENV)/bin/mpiexec
# EXTRAS=test installs without the DOLFINx wheel (DOLFINx from conda-forge / Docker instead)
EXTRAS ?= wheel,test
NP ?= 2

.PHONY: venv demo test test-serial test-parallel test-slow lint benchmarks benchmarks-report \
	meshes clean

$(VENV)/.installed: pyproject.toml
	@if [ -z "$(PYTHON)" ]; then echo "error: no Python >= 3.12 found (set PYTHON=...)"; exit 1; fi
	@echo "using $(PYTHON) ($$($(PYTHON) --version))"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@# setuptools warns on every editable install of a flat layout; the message is not ours to fix
	PYTHONWARNINGS="ignore:Editable installation" $(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	@touch $@

venv: $(VENV)/.installed

demo: venv
	$(PY) demos/compress.py

test: test-serial test-parallel

# --durations: the slowest tests of every serial run, so the suite's time budget stays visible;
# -n: one worker per core (each process runs one BLAS thread), a test module per worker at a
# time so that module fixtures are computed once
test-serial: venv
	$(PY) -m pytest -q -p no:randomly --durations=8 -n $(NP) --dist loadscope

test-parallel: venv
	$(MPIEXEC) -n $(NP) $(PY) -m pytest -q -m "parallel and not slow" -p no:cacheprovider \
		-p no:randomly

# the heavier checks: full-size demos, longer compressions (serial, then the parallel ones)
test-slow: venv
	$(PY) -m pytest -q -m slow -p no:randomly
	$(MPIEXEC) -n $(NP) $(PY) -m pytest -q -m "slow and parallel" -p no:cacheprovider \
		-p no:randomly

lint: venv
	$(VENV)/bin/ruff check hydrogel_dolfinx tests demos benchmarks meshes

# every benchmark (hours; resumable); fails when one does
benchmarks: venv
	$(PY) benchmarks/run_all.py

# every report and RESULTS.md from the committed raw results in benchmarks/data (seconds)
benchmarks-report: venv
	$(PY) benchmarks/run_all.py --report-only

meshes: venv
	$(PY) meshes/generate.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache results
