# Set-up and checks for sb3-sap. Every target makes its own virtual environment in $(VENV).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# A CPU build of PyTorch; installed first, so that the package's torch>=2.3 pulls nothing more.
TORCH ?= torch==2.13.0

.PHONY: venv install train test lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH)

venv: $(BIN)/python

install: venv
	$(BIN)/python -m pip install --quiet -e ".[extra]"

# Train SAP on Pendulum-v1 with hyperparams/sap.yml and print its evaluation return.
train: install
	$(BIN)/python -m sb3_sap.quickstart --env Pendulum-v1

lint: venv
	$(BIN)/python -m pip install --quiet -e ".[tests]"
	$(BIN)/ruff check .

# Install what the tests need and run them.
test: lint
	$(BIN)/python -m pytest -n 2 tests

clean:
	rm -rf $(VENV) build *.egg-info
