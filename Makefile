# make demo: create .venv if needed, install everything, run the main job on the simulator.
# make test: same set-up, then the whole test suite.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# DDS stays on loopback, on a domain of its own (override ROS_DOMAIN_ID to run several at once)
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 90
export MPLBACKEND := Agg

.PHONY: demo test bench install clean msgs foxglove

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip 'setuptools<80' wheel
	$(PY) -m pip install -q --disable-pip-version-check -e '.[ros,logs,fleet,pybamm,test,msgs,cli]'
	# ros2 launch/run/topic from ../shared/vendor/ros2-jazzy (copied to build/ros2cli, pip-installed)
	$(PY) scripts/install_ros2_cli.py
	touch $(STAMP)

install: $(STAMP)

# px4_msgs (PX4 BatteryStatus.msg from ../shared), uav_prognosis_msgs, composition_interfaces: colcon from the wheels, into build/msgs (the tests build them too)
msgs: $(STAMP)
	$(PY) scripts/build_msgs.py px4_msgs uav_prognosis_msgs composition_interfaces

# Foxglove Studio 1.48's open-source core (@foxglove/studio-base, MPL-2.0) + React 17, pinned by
# tools/foxglove/package-lock.json, npm ci into build/foxglove (kept; without npm: a note, the test skips)
foxglove:
	$(PYTHON) scripts/install_foxglove.py

demo: $(STAMP)
	$(VENV)/bin/uav-prognosis demo --out out/demo

test: $(STAMP) foxglove
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q test

# the benchmarks that print the figures in the README (ProgPy side by side: bench/progpy/run.sh)
bench: $(STAMP)
	$(PY) bench/bench_core.py
	$(PY) bench/bench_replay.py
	$(PY) bench/bench_nodes.py
	$(PY) bench/bench_eval.py
	$(PY) bench/bench_pybamm.py

clean:
	rm -rf out build install log .pytest_cache
