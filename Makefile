# Two commands do all the setup on a fresh machine (see README.md):
#   make train  - create .venv if needed, install the package, train the simulated robot (the main job)
#   make test   - create .venv if needed, install the package with its test extra, run the tests
#   make demo   - a one-minute look at the env: a standing and a random policy
#   make watch  - the shipped trained policies (policies/) walking in the simulator
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: train demo watch test bench install clean

$(STAMP): setup.cfg pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -c constraints.txt -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

train: $(STAMP)
	$(BIN)/python -m train.train $(ARGS)

demo: $(STAMP)
	$(BIN)/python -m train.demo $(ARGS)

# ARGS default: the four-task policies on their run's schedule; e.g. ARGS="policies/flat-2task --video videos/".
watch: $(STAMP)
	$(BIN)/python -m train.watch $(or $(ARGS),policies/flat-4task)

# pytest exits 5 when it collected no tests: a failure here, not a pass.
test: $(STAMP)
	$(BIN)/python -m pytest $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m bench.sim_throughput $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
