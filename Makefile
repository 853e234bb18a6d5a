# URPlanner build and set-up. `make demo` and `make test` work on a fresh clone: they create
# .venv from the pinned requirements, patch the ROS wheels, and build the colcon workspace.
# Stamp files make a second run with nothing changed skip pip and colcon entirely.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test
.DELETE_ON_ERROR:

ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
VENV := $(ROOT)/.venv
WS := $(ROOT)/ros2_ws
PYTHON ?= python3
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# The machine's pip config names local index folders that lack most projects; pip warns
# once per such project. The filter keeps pip's real output and its exit status.
PIP_QUIET := 2>&1 | { grep -v 'is ignored: it is neither a file nor a directory' || true; }
# Empty: a ROS domain per run, derived from the shell's PID; set to pin it (0-101).
TEST_DOMAIN_ID ?=

# The wheels' bootstrapper re-executes Python once with LD_LIBRARY_PATH set, guarded by this
# variable; inherited from another venv it would skip that step for ours.
unexport _ROS_WHEELS_BOOTSTRAP_COMPLETE

STAMP_VENV := $(VENV)/.stamp-venv
STAMP_REQ := $(VENV)/.stamp-requirements
STAMP_CORE := $(VENV)/.stamp-core
STAMP_FIX := $(VENV)/.stamp-wheel-fix
STAMP_COLCON := $(WS)/install/.stamp-colcon
STAMP_KERNELS := $(VENV)/.stamp-kernels

WS_SRC := $(shell find $(WS)/src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' \
	-not -path '*.egg-info/*')
CORE_META := $(addprefix $(WS)/src/urplanner_core/,setup.py setup.cfg package.xml)
CORE_SRC := $(filter $(WS)/src/urplanner_core/urplanner_core/%.py,$(WS_SRC))

# Environment for building and running against the pip ROS 2 wheels (no /opt/ros). The
# generated setup.bash reads unset variables, so it is sourced without `set -u`.
ROS_BASE_ENV := export PATH="$(VENV)/bin:$$PATH" AMENT_PREFIX_PATH="$(VENV)" \
	CMAKE_PREFIX_PATH="$(VENV)" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
ROS_ENV := $(ROS_BASE_ENV); set +u; source "$(WS)/install/setup.bash"; set -u

.PHONY: setup build test test-fast demo lint clean distclean freeze

# The colcon build and the kernels' compilation need each other's nothing: they run side
# by side (a minute each on a fresh clone).
setup: $(STAMP_REQ) $(STAMP_CORE) $(STAMP_FIX)
	@$(MAKE) --no-print-directory -j2 $(STAMP_COLCON) $(STAMP_KERNELS)

build: $(STAMP_COLCON)

$(STAMP_VENV):
	$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11) and "need Python 3.11")'
	[ -x "$(PY)" ] || $(PYTHON) -m venv "$(VENV)"
	$(PIP) install -q --upgrade pip==26.3 $(PIP_QUIET)
	touch $@

$(STAMP_REQ): requirements.txt constraints.txt $(STAMP_VENV)
	$(PIP) install -q -r requirements.txt $(PIP_QUIET)
	touch $@

$(STAMP_CORE): $(CORE_META) $(STAMP_REQ)
	$(PIP) install -q --no-deps --no-build-isolation -e "$(WS)/src/urplanner_core" $(PIP_QUIET)
	touch $@

$(STAMP_FIX): tools/fix_ros_wheels.py $(STAMP_REQ)
	$(PY) tools/fix_ros_wheels.py "$(VENV)" | tail -n 1
	touch $@

$(STAMP_COLCON): $(WS_SRC) $(STAMP_FIX) $(STAMP_REQ)
	$(ROS_BASE_ENV); cd "$(WS)" && colcon build --symlink-install \
		--cmake-args -DPython3_EXECUTABLE="$(PY)" -DBUILD_TESTING=OFF
	touch $@

# The numba kernels compiled into their cache once, in one process, before tests or nodes
# start many processes that would each compile them (urplanner_core/compile_kernels.py).
$(STAMP_KERNELS): $(CORE_SRC) $(STAMP_CORE)
	$(PY) -m urplanner_core.compile_kernels
	touch $@

lint: $(STAMP_REQ)
	$(VENV)/bin/ruff check .

# The full suite (what CI runs). pytest.ini gives every test a timeout (a hang fails with
# the stack of every thread instead of blocking the run). The tests run in TEST_WORKERS
# pytest-xdist workers, a module's tests in one worker (--dist loadfile); each worker has
# ROS domains of its own (tests/conftest.py). TEST_WORKERS=0: one process, no xdist.
# PYTEST_ARGS go to pytest.
PYTEST_ARGS ?=
TEST_WORKERS ?= 2
XDIST = $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)
define run_pytest
	$(ROS_ENV); \
	domain="$(TEST_DOMAIN_ID)"; export ROS_DOMAIN_ID="$${domain:-$$(( $$$$ % 50 + 1 ))}"; \
	echo "pytest with ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ($(TEST_WORKERS) workers)"; \
	rc=0; $(PY) -m pytest tests $(XDIST) $(1) $(PYTEST_ARGS) || rc=$$?; \
	if [ "$$rc" -eq 5 ]; then echo "make test: pytest collected no tests" >&2; fi; \
	exit "$$rc"
endef

test: setup lint
	$(call run_pytest,)

# The edit loop: the pure core and in-process tests, without the ones marked `slow` (worker
# pools, node subprocesses, trainings, shipped-policy evaluations, full OMPL budgets).
test-fast: setup lint
	$(call run_pytest,-m "not slow")

# The ROS demo (planner_server, fake_arm, task executive, basket + replanner, recorder, bag
# analysis); `.venv/bin/urplanner demo` is the ROS-free core demo. DEMO_ARGS go to
# urplanner_demo (e.g. DEMO_ARGS="--goals 3 --basket-seconds 5").
DEMO_ARGS ?=
demo: setup
	$(ROS_ENV); export ROS_DOMAIN_ID="$${ROS_DOMAIN_ID:-$$(( $$$$ % 90 + 10 ))}"; \
	"$(WS)/install/urplanner_ros/lib/urplanner_ros/urplanner_demo" $(DEMO_ARGS)

# Regenerate constraints.txt from the current venv after changing requirements.txt.
freeze: $(STAMP_REQ)
	$(PY) tools/freeze_constraints.py > constraints.txt

clean:
	rm -rf "$(WS)/build" "$(WS)/install" "$(WS)/log" .pytest_cache .ruff_cache .hypothesis

distclean: clean
	rm -rf "$(VENV)"
