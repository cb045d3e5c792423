# The two commands a new user needs: `make demo` and `make test`.
# Both create .venv from the pinned requirements when it is missing.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.wmr-installed
# the venv as an ament prefix, so that `ros2 run wmr ...` / `ros2 launch wmr ...` find the package
# with AMENT_PREFIX_PATH=.venv (docs/robot.md, "In this repository's venv")
PREFIX_MARK := $(VENV)/share/ament_index/resource_index/packages/wmr
BUILD := build

# ROS environment for every run: no packets leave the machine and rclpy's log files go inside the
# build tree instead of ~/.ros/log. The ROS domain is taken under a lock by the tests (test/conftest.py)
# and by `wmr run`/`demo` (wmr_common/ros_domain.py): an explicit ROS_DOMAIN_ID is honoured by the tests.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_LOG_DIR := $(CURDIR)/$(BUILD)/ros_log
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)

# The firmware (firmware/, docs/firmware.md) needs the Arm cross compiler and a host C compiler.
# As root (CI) `make test` installs what is missing; otherwise it stops with the command to run.
FIRMWARE_PACKAGES := gcc-arm-none-eabi binutils-arm-none-eabi gcc libc6-dev make

.PHONY: demo test test-fast lint bench venv clean toolchain firmware

venv: $(STAMP) $(PREFIX_MARK)

# requirements.lock is a freeze of a Python 3.11 venv: exact versions there; on other Pythons the
# ranges of requirements.txt resolve (e.g. numpy and crc releases that still support 3.10).
$(STAMP): requirements.txt requirements.lock setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.txt \
	    $$($(BIN)/python -c 'import sys; print("-c requirements.lock" if sys.version_info[:2] == (3, 11) else "")')
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

# the index marker and share/wmr/{package.xml,launch/*,config/*} as links to the checkout's files (what
# `colcon build --symlink-install` gives: ros2 launch does not look into linked folders); the console
# scripts are in .venv/lib/wmr already (setup.cfg)
$(PREFIX_MARK): $(STAMP) package.xml $(wildcard launch/*.py config/*.yaml)
	rm -rf $(VENV)/share/wmr
	mkdir -p $(dir $(PREFIX_MARK)) $(VENV)/share/wmr/launch $(VENV)/share/wmr/config
	ln -s $(CURDIR)/package.xml $(VENV)/share/wmr/package.xml
	for f in launch/*.py config/*.yaml; do ln -s $(CURDIR)/$$f $(VENV)/share/wmr/$$f; done
	touch $(PREFIX_MARK)

demo: $(STAMP) $(PREFIX_MARK)
	$(BIN)/python -m wmr_bringup.cli demo

toolchain:
	@missing=""; for tool in arm-none-eabi-gcc arm-none-eabi-objcopy gcc; do \
	    command -v $$tool >/dev/null 2>&1 || missing="$$missing $$tool"; done; \
	if [ -n "$$missing" ]; then \
	    if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	        echo "installing the firmware toolchain (missing:$$missing)"; \
	        apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $(FIRMWARE_PACKAGES); \
	    else \
	        echo "error: the firmware toolchain is missing:$$missing"; \
	        echo "run:   sudo apt-get update && sudo apt-get install -y $(FIRMWARE_PACKAGES)"; \
	        exit 1; \
	    fi; \
	fi

# the robot image (with its size report) and the core's host unit tests (sanitizers)
firmware: toolchain $(STAMP)
	$(MAKE) -C firmware PYTHON=$(CURDIR)/$(BIN)/python all test host-lib

# ruff (configured in ruff.toml) before any test
lint: $(STAMP)
	$(BIN)/ruff check .

test: lint $(STAMP) $(PREFIX_MARK) firmware
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/python -m pytest

# the inner loop: unit tests without the slow and wall-clock-paced ones (under a minute)
test-fast: lint $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	$(BIN)/python -m pytest test/unit -q -m "not slow and not realtime"

bench: $(STAMP)
	mkdir -p $(ROS_LOG_DIR)
	for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(BUILD) *.egg-info
	$(MAKE) -C firmware clean
