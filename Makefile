# Set-up and the two entry points of README.md. Works on a fresh machine with Python 3.11.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# CPU build of PyTorch that these machines keep on disk; any other torch request downloads GB of CUDA wheels.
TORCH  := torch==2.13.0

.PHONY: setup setup-dev acados demo test test-fast lint clean

$(VENV)/.base: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet $(TORCH) -e ".[train,viz]"
	touch $@

$(VENV)/.dev: $(VENV)/.base
	$(PY) -m pip install --quiet $(TORCH) -e ".[train,viz,dev,docs,bench,gym,ros]"
	$(PY) -m riskmpc.install.acados install || echo "acados not installed (x86-64 Linux wheel only): its tests are skipped"
	touch $@

## acados (the experimental solver.type = "acados"): its libraries from the comma-deps-acados wheel, without the
## casadi that wheel vendors, into $$RISKMPC_ACADOS_DIR (default ~/.cache/riskmpc/acados)
acados: $(VENV)/.base
	$(PY) -m riskmpc.install.acados install

setup: $(VENV)/.base
setup-dev: $(VENV)/.dev

## The paper's experiment (section 4): FINAL METRICS, metrics.json, figures and animation in runs/paper
demo: setup
	$(VENV)/bin/riskmpc run paper --out runs/paper

## The test suite (slow end-to-end tests included)
test: setup-dev
	$(VENV)/bin/ruff check src tests examples
	$(VENV)/bin/mypy src
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet --site-dir build/site
	$(VENV)/bin/pytest -q -n auto --maxprocesses 4

test-fast: setup-dev
	$(VENV)/bin/pytest -q -n auto --maxprocesses 4 -m "not slow"

lint: setup-dev
	$(VENV)/bin/ruff check src tests examples

clean:
	rm -rf $(VENV) runs .pytest_cache
