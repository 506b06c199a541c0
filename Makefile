# Two commands for users: `make demo` (the main job) and `make test`. Both run `make setup` first.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
BUILD := build/mav_explore_msgs

# DDS stays on this machine; a caller may pick another domain.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 41
export AMENT_PREFIX_PATH := $(abspath $(VENV))

MSG_SOURCES := $(wildcard mav_explore_msgs/msg/*.msg mav_explore_msgs/srv/*.srv mav_explore_msgs/action/*.action) \
               mav_explore_msgs/CMakeLists.txt mav_explore_msgs/package.xml

.PHONY: setup test demo bench clean

setup: $(VENV)/.package-stamp

# strace is what the loopback-only test watches DDS with; cmake and a C++ compiler build mav_explore_msgs; ip
# (iproute2) makes the multi-host test's network namespaces.
$(VPY):
	@for tool in strace cmake g++ ip:iproute2; do command -v $${tool%%:*} > /dev/null || MISSING="$$MISSING $${tool##*:}"; done; \
	if [ -n "$$MISSING" ]; then apt-get update -qq && apt-get install -y -qq $$MISSING > /dev/null; fi
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip

# The wheels' CMake exports name include folders of the machine they were built on; point them at this venv.
$(VENV)/.deps-stamp: requirements/ros.txt requirements/python.txt | $(VPY)
	$(VPY) -m pip install --quiet -r requirements/ros.txt -r requirements/python.txt
	PYINC=$$($(VPY) -c 'import sysconfig; print(sysconfig.get_paths()["include"])'); \
	NPINC=$$($(VPY) -c 'import numpy; print(numpy.get_include())'); \
	sed -i -E "s#/opt/python/cp[0-9]+-cp[0-9]+/include/python3\.[0-9]+#$$PYINC#g; \
	           s#/opt/python/cp[0-9]+-cp[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/_core/include#$$NPINC#g" \
	    $(VENV)/share/*/cmake/*Export.cmake
	touch $@

$(VENV)/.msgs-stamp: $(VENV)/.deps-stamp $(MSG_SOURCES)
	cmake -S mav_explore_msgs -B $(BUILD) -DCMAKE_PREFIX_PATH=$(abspath $(VENV)) \
	    -DPython3_EXECUTABLE=$(abspath $(VPY)) -DCMAKE_INSTALL_PREFIX=$(abspath $(VENV)) -DBUILD_TESTING=OFF > /dev/null
	cmake --build $(BUILD) -j2 > /dev/null
	cmake --install $(BUILD) > /dev/null
	touch $@

PACKAGE_SOURCES := setup.py setup.cfg package.xml $(wildcard config/*.yaml) $(wildcard config/*.json) $(wildcard launch/*.xml) \
                   $(shell find mav_explore_ros mav_explore_mapper mav_explore_bag mav_explore_planning mav_explore_rl mav_explore_missions mav_explore_cli -name '*.py') \
                   $(wildcard mav_explore_rl/models/*.pt) $(wildcard mav_explore_rl/models/*.json)

# Installed like colcon installs it: console scripts in .venv/bin, package.xml, config and the ament index marker
# under share/, and the layout `ros2 run` looks up: <prefix>/lib/mav_explore/<exe>.
$(VENV)/.package-stamp: $(VENV)/.msgs-stamp $(PACKAGE_SOURCES)
	rm -rf build/lib  # setuptools builds here and would install modules since deleted from the sources
	$(VPY) -m pip install --quiet --no-deps --no-build-isolation .
	$(VPY) -c 'from mav_explore_missions.evaluation import warm_up; warm_up()'  # numba's kernels compiled once, here
	$(VPY) -c 'from mav_explore_rl.env import MavExploreEnv; MavExploreEnv(world="rooms:seed=0,width=12,height=8", \
	    denoiser=None).reset(seed=0)'  # and the frontier shaping's
	mkdir -p $(VENV)/lib/mav_explore
	for exe in $$($(VPY) -c 'from importlib.metadata import distribution; \
	        print(" ".join(e.name for e in distribution("mav_explore").entry_points if e.group == "console_scripts"))'); do \
	    ln -sf ../../bin/$$exe $(VENV)/lib/mav_explore/$$exe; done
	grep -q 'mav_explore: ament index' $(VENV)/bin/activate || printf '%s\n' \
	    '# mav_explore: ament index of this venv; DDS stays on this machine unless the caller widened it' \
	    'export AMENT_PREFIX_PATH="$$VIRTUAL_ENV$${AMENT_PREFIX_PATH:+:$$AMENT_PREFIX_PATH}"' \
	    'export ROS_AUTOMATIC_DISCOVERY_RANGE="$${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"' >> $(VENV)/bin/activate
	touch $@

test: setup
	$(VPY) -m pytest test

demo: setup
	$(VENV)/bin/mav-explore demo

bench: setup
	$(VENV)/bin/mav-explore bench

clean:
	rm -rf $(VENV) build
