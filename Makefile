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

$(STAMP): pyproject.toml plugins/lerobot_robot_openmanipulator_x/pyproject.toml | $(PY)
	$(PY) -m pip install -e ".[dev]" -e plugins/lerobot_robot_openmanipulator_x
	touch $(STAMP)

install: $(STAMP)

# The main job; each run gets its own folder, so nothing earlier is overwritten.
run: install
	$(PY) cli.py pipeline --task reach-valve --out runs/pipeline-$$(date +%Y%m%d-%H%M%S)

test: install
	$(PY) -m pytest

bench: install
	$(PY) benchmarks/env_speed.py && $(PY) benchmarks/record_speed.py && $(PY) benchmarks/bc_speed.py

clean:
	rm -rf $(VENV) build *.egg-info
