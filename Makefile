# Set-up and checks for sb3-sap. Every target makes its own virtual environment in $(VENV).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# PyTorch, installed first so that the package's torch range pulls nothing more. Which build this is depends
# on pip's index: on this project's machines pip finds a CPU build of 2.13.0 on local disk; from PyPI on
# Linux x86_64 the same pin is the CUDA build (several GB). For a CPU build there, pass PyTorch's own CPU
# wheel index: make TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu".
TORCH ?= torch==2.13.0

.PHONY: venv install train test test-wheel lint docs results clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH)

venv: $(BIN)/python

install: venv
	$(BIN)/python -m pip install --quiet -e ".[extra]"

# Train SAP on Pendulum-v1 with rl-zoo3 and hyperparams/sap.yml, printing its evaluation return every 2,000 steps.
train: install
	$(BIN)/python -m pip install --quiet -e ".[zoo]"
	$(BIN)/python -m rl_zoo3.train --algo sap --env Pendulum-v1 --eval-freq 2000 --eval-episodes 10 -f logs/

lint: venv
	$(BIN)/python -m pip install --quiet -e ".[tests]"
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# Install what the tests need and run them.
test: lint
	$(BIN)/python -m pytest -n 2 tests

# Install the docs extra and build the HTML site in docs/_build/html; every warning is an error.
docs: venv
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	$(BIN)/python -m sphinx -W --keep-going -b html docs docs/_build/html

# Regenerate every results file of benchmarks/results (tables and figures) from the committed records; nothing
# trains or is timed. tests/test_benchmarks.py holds the committed files equal to what this writes.
results: venv
	$(BIN)/python -m pip install --quiet -e ".[benchmarks]"
	$(BIN)/python -m benchmarks all

# Build a wheel, install it (not the source tree) in its own venv, and run the rl-zoo3 tests against it.
WHEEL_VENV ?= .venv-wheel
test-wheel:
	rm -rf dist $(WHEEL_VENV)
	$(PYTHON) -m venv $(WHEEL_VENV)
	$(WHEEL_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(WHEEL_VENV)/bin/python -m pip install --quiet $(TORCH)
	$(WHEEL_VENV)/bin/python -m pip wheel --quiet --no-deps --wheel-dir dist .
	$(WHEEL_VENV)/bin/python -m pip install --quiet "$$(ls dist/sb3_sap-*.whl)[tests]"
	cd dist && $(abspath $(WHEEL_VENV))/bin/python -c "import sb3_sap, sys; assert 'site-packages' in sb3_sap.__file__, sb3_sap.__file__"
	$(WHEEL_VENV)/bin/pytest -p no:cacheprovider tests/test_zoo.py
	rm -rf dist build

clean:
	rm -rf $(VENV) $(WHEEL_VENV) dist build *.egg-info docs/_build
