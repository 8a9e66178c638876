# Set-up and entry points. `make run` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

export MPLBACKEND ?= Agg
export HF_HUB_OFFLINE ?= 1

.PHONY: install run test docs bench peers clean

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

# The documentation site, into site/ (offline; strict: a warning, a broken link or anchor fails it).
docs: install
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict

bench: install
	$(PY) benchmarks/env_speed.py && $(PY) benchmarks/record_speed.py && $(PY) benchmarks/bc_speed.py

# Benchmark-only environment for peers no one here wrote (benchmarks/peers_*.py): .venv-peers sees all of .venv
# (bc2rl's editable install and every dependency, unchanged, through a .pth file) and adds
# benchmarks/peers/requirements.txt with --no-deps, so .venv itself never holds them.
PEERS      := .venv-peers
PEERS_PY   := $(PEERS)/bin/python
PEERS_STAMP := $(PEERS)/.installed

# .venv is installed if missing, never updated here: the peers run against it as it is.
$(PEERS_STAMP): benchmarks/peers/requirements.txt
	test -f $(STAMP) || $(MAKE) install
	$(PY) -m venv $(PEERS)
	venv_site=$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') && \
	peers_site=$$($(PEERS_PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])') && \
	echo "import site; site.addsitedir('$$venv_site')" > "$$peers_site/bc2rl-venv.pth"
	$(PEERS_PY) -m pip install --no-deps -r benchmarks/peers/requirements.txt
	$(PEERS_PY) -c "from imitation.algorithms import bc, dagger, sqil; import bc2rl"
	touch $(PEERS_STAMP)

peers: $(PEERS_STAMP)

clean:
	rm -rf $(VENV) $(PEERS) build *.egg-info
