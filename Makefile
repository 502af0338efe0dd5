# Two commands for a newcomer: `make train` and `make test`. Each creates .venv and installs
# the project into it when it is missing or older than pyproject.toml.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.deepcq-installed

.PHONY: setup test test-slow train bench reproduce report extensions docs clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

train: $(STAMP)
	$(BIN)/python train.py experiment=quick

bench: $(STAMP)
	$(BIN)/python -m deepcq.bench

reproduce: $(STAMP)
	$(BIN)/python -m deepcq.reproduce $(ARGS)
	$(BIN)/python -m deepcq.report

report: $(STAMP)
	$(BIN)/python -m deepcq.report

extensions: $(STAMP)
	$(BIN)/python -m deepcq.extensions partner $(ARGS)
	$(BIN)/python -m deepcq.extensions stop $(ARGS)
	$(BIN)/python -m deepcq.extensions escape $(ARGS)

docs: $(STAMP)
	$(BIN)/python -m deepcq.envs.docs

clean:
	rm -rf $(VENV) outputs multirun
