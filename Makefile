# Set-up and the main entry points. `make demo` and `make test` create .venv on first use,
# install the pinned dependencies and the package, and reuse all of it on later runs.
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# DDS discovery stays on this machine (loopback only), for the tests and the demo alike.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: demo test bench venv clean

out:
	mkdir -p out

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	@# colcon crawls its base path: keep it out of the virtual environment.
	@touch $(VENV)/COLCON_IGNORE
	$(VPY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(VPY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@# setup.cfg installs the executables where `ros2 run` looks (lib/tdrive); put them on the venv's PATH too.
	@for exe in $(VENV)/lib/tdrive/*; do ln -sf ../lib/tdrive/$$(basename $$exe) $(VENV)/bin/; done
	@touch $(STAMP)

# The main job: the model's summary, then the prototype scene through the whole stack as processes
# (plant, stage_detector, preload_controller, recorder), its bag and report under out/runs/.
demo: $(STAMP) | out
	$(VENV)/bin/tdrive demo
	$(VENV)/bin/tdrive run prototype --json out/prototype.json

test: $(STAMP)
	$(VPY) -m pytest

bench: $(STAMP)
	$(VENV)/bin/tdrive bench all

clean:
	rm -rf $(VENV) build install log *.egg-info
