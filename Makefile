# FLORA-ROS: `make demo` sets up and runs the main job; `make test` sets up and runs the tests.
# Setup is idempotent: a second run only checks stamps (seconds).

PYTHON ?= python3.11
VENV ?= .venv
VPY := $(VENV)/bin/python
INSTALL_STAMP := $(VENV)/.flora-install-stamp
# Every ROS process the Makefile starts stays on loopback (see NOTES.md) and off other graphs.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MUJOCO_GL ?= egl

.PHONY: setup test demo lint bench clean system-deps

setup: system-deps $(INSTALL_STAMP)
	@$(VPY) -m flora_msgs_py.build

system-deps:
	@bash docker/install_system_deps.sh

$(VPY):
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade "pip>=24" "setuptools>=77" wheel

# Reinstall only when the dependency declarations change.
$(INSTALL_STAMP): pyproject.toml requirements/constraints.txt | $(VPY)
	$(VPY) -m pip install --quiet -c requirements/constraints.txt -e ".[ros,ros-build,dev]"
	@touch $(INSTALL_STAMP)

test: setup
	$(VPY) -m ruff check .
	$(VPY) -m pytest -q

demo: setup
	$(VENV)/bin/flora demo --task box_open

lint: setup
	$(VPY) -m ruff check .
	$(VPY) -m ruff format --check .

clean:
	rm -rf build $(VENV)
