# Two-command quick start: `make demo` and `make test`. Both set up .venv first (idempotent).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.rewag-installed

# DDS must never discover beyond this machine; ament must find packages installed in the venv.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH),)
export PIP_DISABLE_PIP_VERSION_CHECK := 1
export MPLBACKEND := Agg

COLCON := $(BIN)/colcon
COLCON_ARGS := --base-paths . --build-base build --install-base install

.PHONY: setup demo test test-py test-colcon build lint bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py package.xml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade 'pip>=24' 'setuptools>=77.0.3,<80' wheel
	$(BIN)/python -m pip install -q -r requirements.txt
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	@touch $@
	@echo "setup: $(VENV) ready ($$($(BIN)/python --version))"

demo: setup
	$(BIN)/rewag demo

build: setup
	source $(BIN)/activate && $(COLCON) build $(COLCON_ARGS) --event-handlers console_direct- \
		--cmake-args -DPYTHON_EXECUTABLE=$(CURDIR)/$(BIN)/python
	@test -x install/rewag_ros/lib/rewag_ros/rewag && echo "build: install/rewag_ros/lib/rewag_ros/rewag"

test: build test-py test-colcon

test-py: setup
	$(BIN)/python -m pytest test -q -p no:cacheprovider

# colcon test runs the linters and the install checks through ament's pytest runner and its
# result files, so `colcon test-result` counts real tests.
test-colcon: build
	source $(BIN)/activate && $(COLCON) test $(COLCON_ARGS) --event-handlers console_direct- \
		--pytest-args -m "linter or install" -p no:cacheprovider
	source $(BIN)/activate && $(COLCON) test-result --test-result-base build --verbose

lint: setup
	$(BIN)/python -m flake8 rewag_ros test setup.py
	$(BIN)/ruff check rewag_ros test setup.py
	@# ament_pep257 prints every file it checks: show only the findings, and fail on them
	$(BIN)/ament_pep257 rewag_ros test setup.py > /dev/null || \
		{ $(BIN)/ament_pep257 rewag_ros test setup.py | grep ': D'; exit 1; }

bench: setup
	$(BIN)/rewag bench sim
	$(BIN)/rewag bench model
	$(BIN)/rewag bench filter

clean:
	rm -rf build install log
