# Two commands: `make test` and `make demo`. Each environment is built by one recipe
# (venv_rule below) from its pinned requirements, once, and again only when its
# requirements file or setup.py changes:
#   .venv        the development pins (requirements-dev.txt) on $(PYTHON), 3.10-3.12;
#   .venv-robot  what Ubuntu 24.04 apt installs beside ROS 2 Jazzy (requirements-robot.txt:
#                Python 3.12, numpy 1.26, scipy 1.11, PyYAML 6.0.1, OpenCV 4.6) on $(ROBOT_PYTHON).
# `make test` runs the whole suite in both; demo, bench and lint use .venv.
PYTHON ?= python3
# PYENV_VERSION only matters where python3.12 is a pyenv shim; elsewhere it is ignored.
ROBOT_PYTHON ?= env PYENV_VERSION=3.12.1 python3.12
VENV ?= .venv
ROBOT_VENV ?= .venv-robot
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ROBOT_STAMP := $(ROBOT_VENV)/.installed
PIP := -m pip install --quiet --disable-pip-version-check

.PHONY: test test-dev test-robot demo demo-anonymous bench lint clean

# $(call venv_rule,VENV,REQUIREMENTS,PYTHON,VERSION_TEST,WANTED,OTHER_PREREQUISITES):
# build VENV with PYTHON (whose version v must pass VERSION_TEST, described by WANTED),
# install REQUIREMENTS and the package (editable), generate the ROS interface packages
# PyPI lacks into it (tools/generate_interfaces.py), and stamp VENV/.installed.
define venv_rule
$(1)/.installed: $(2) $(6) setup.py setup.cfg tools/generate_interfaces.py
	@$(3) -c 'import sys; v = sys.version_info[:2]; sys.exit(0 if $(4) else 1)' 2>/dev/null \
		|| { echo "make: $(1) needs $(5); '$(3)' is missing or another version. Install it or name another interpreter, e.g. make PYTHON=python3.11 ROBOT_PYTHON=python3.12" >&2; exit 1; }
	@test -x $(1)/bin/python || $(3) -m venv $(1)
	$(1)/bin/python $(PIP) -r $(2)
	$(1)/bin/python $(PIP) --no-deps --no-build-isolation -e .
	$(1)/bin/python tools/generate_interfaces.py $(1)/bin/python
	@touch $$@
endef

$(eval $(call venv_rule,$(VENV),requirements-dev.txt,$(PYTHON),(3, 10) <= v <= (3, 12),Python 3.10-3.12 (ROS 2 Jazzy wheels),requirements.txt))
$(eval $(call venv_rule,$(ROBOT_VENV),requirements-robot.txt,$(ROBOT_PYTHON),v == (3, 12),Python 3.12 (as Ubuntu 24.04 has),))

# Both suites run at once (their environments are built at once too): each waits on DDS
# discovery and child processes much of the time, so two share the 2-core CI machine
# better than one after the other. ROS tests claim their own ROS_DOMAIN_ID
# (test/conftest.py). Each suite's output is printed whole when it ends. One BLAS thread
# each: the matrices are small, and two suites with two BLAS threads apiece on two cores
# spend their time waiting on each other's threads.
test:
	@echo "make test: the suite in $(VENV) and, with the robot's libraries, in $(ROBOT_VENV), both at once; each one's output appears when it ends"
	@OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 \
		$(MAKE) --no-print-directory -j2 --output-sync=target test-dev test-robot

test-dev: $(STAMP)
	$(PY) -m pytest

test-robot: $(ROBOT_STAMP)
	@echo "make test-robot: the suite with the robot's libraries ($(ROBOT_VENV): requirements-robot.txt)"
	$(ROBOT_VENV)/bin/python -m pytest

demo: $(STAMP)
	$(PY) -m uncal_localizer.tools.demo

# One BLAS thread: on a loaded 2-core machine OpenBLAS's threads cost the node most of a
# frame's time (latency median 216 ms and 43 % availability measured with them, 7 ms without).
demo-anonymous: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(PY) -m uncal_localizer.tools.demo --scenario zoom_steps \
		--anonymous-share 0.5 --out demo_out/anonymous

bench: $(STAMP)
	$(PY) $(PIP) -r bench/requirements.txt
	$(PY) -m bench

lint: $(STAMP)
	$(PY) -m pytest -m "flake8 or pep257"

clean:
	rm -rf $(VENV) $(ROBOT_VENV) build install log *.egg-info .pytest_cache .hypothesis
