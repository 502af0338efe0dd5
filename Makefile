# Two commands for a newcomer: `make train` and `make test`. Each creates .venv and installs
# the project into it when it is missing or older than pyproject.toml.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.deepcq-installed

.PHONY: setup test test-slow train bench reproduce report extensions compare docs benchmarl pogema clean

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
	$(BIN)/python -m deepcq.report --docs docs

report: $(STAMP)
	$(BIN)/python -m deepcq.report --docs docs

extensions: $(STAMP)
	$(BIN)/python -m deepcq.extensions partner docs=docs $(ARGS)
	$(BIN)/python -m deepcq.extensions stop docs=docs $(ARGS)
	$(BIN)/python -m deepcq.extensions escape docs=docs $(ARGS)
	$(BIN)/python -m deepcq.extensions detector docs=docs $(ARGS)

# docs/neural_compare.md: the 44 rows of tabular against mlp at the thesis's protocol, 50 trials each, but
# cq and gcq on CIT (5 trials and a 1,000-step cap: at 50 trials they take hours) and gpcq on pursuit 5-7
# (5 trials, a 100-step cap), each reduced on both sides (docs/neural.md, "The comparison on the compiled engine")
COMPARE := $(BIN)/python -m deepcq.compare jobs=2 backend.num_threads=1 docs=docs previous=docs/neural_compare_torch.md
compare: $(STAMP)
	$(COMPARE) trials=50 methods=pcq,gpcq,gpcqbd,gpcqwu games=tunnel_to_goal,isr,cit,tunnel_to_goal3,cmu $(ARGS)
	$(COMPARE) trials=50 methods=cq,gcq games=tunnel_to_goal,isr,tunnel_to_goal3,cmu $(ARGS)
	$(COMPARE) trials=5 methods=cq,gcq games=cit max_steps=1000 tabular_from=none $(ARGS)
	$(COMPARE) trials=50 methods=gpcqwu games=pursuit1,pursuit2,pursuit3,pursuit4,pursuit5,pursuit6,pursuit7 $(ARGS)
	$(COMPARE) trials=50 methods=gpcq games=pursuit1,pursuit2,pursuit3,pursuit4 backend.tie_tolerance=0.5 $(ARGS)
	$(COMPARE) trials=5 methods=gpcq games=pursuit5,pursuit6,pursuit7 pursuit_max_steps=100 backend.tie_tolerance=0.5 $(ARGS)

docs: $(STAMP)
	$(BIN)/python -m deepcq.envs.docs docs=docs

# BenchMARL 1.5 pins torchrl < 0.12, so it gets an environment of its own (README, "BenchMARL")
BENCHMARL_VENV := .venv-benchmarl
benchmarl:
	@test -x $(BENCHMARL_VENV)/bin/python || $(PYTHON) -m venv $(BENCHMARL_VENV)
	$(BENCHMARL_VENV)/bin/python -m pip install --quiet "benchmarl==1.5.2" pytest -e .
	$(BENCHMARL_VENV)/bin/python -m deepcq.benchmarl_task $(ARGS)

# pogema 1.4.0 pins gymnasium 0.28.1, numpy <= 1.26.4, pydantic <= 1.9.1: an environment of its own that
# runs only POGEMA; deepcq.neural.pogema_bridge drives it over a pipe (docs/generalisation.md, "Inside POGEMA")
POGEMA_VENV := .venv-pogema
pogema:
	@test -x $(POGEMA_VENV)/bin/python || $(PYTHON) -m venv $(POGEMA_VENV)
	$(POGEMA_VENV)/bin/python -m pip install --quiet "pogema==1.4.0"

clean:
	rm -rf $(VENV) $(BENCHMARL_VENV) $(POGEMA_VENV) outputs multirun
