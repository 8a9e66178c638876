# Set-up and entry points. `make run` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

export MPLBACKEND ?= Agg
export HF_HUB_OFFLINE ?= 1

.PHONY: install run test bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

run: install
	$(PY) cli.py experts

test: install
	$(PY) -m pytest

bench: install
	$(PY) benchmarks/env_speed.py

clean:
	rm -rf $(VENV) build *.egg-info
