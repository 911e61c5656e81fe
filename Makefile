# AirPulse flight stack. `make test` and `make sim` set everything up first.
.PHONY: setup test test-fast lint sim bench clean
VENV := .venv
PY := $(VENV)/bin/python
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

setup:
	@scripts/setup.sh

lint: setup
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/mypy

# the edit loop: the ROS-free cores and the tools, without the slow tests (under a minute)
test-fast: setup
	$(PY) -m pytest tests/cores tests/tools -m "not slow" -q

test: setup lint
	$(PY) -m pytest tests

sim: setup
	$(VENV)/bin/airpulse sim

bench: setup
	$(VENV)/bin/airpulse bench all

clean:
	rm -rf $(VENV) build install log
