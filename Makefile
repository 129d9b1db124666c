# Two commands: `make test` and `make demo`. Both build .venv from the pinned requirements
# once, and again only when a requirements file or setup.py changes.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test demo bench lint clean

$(STAMP): requirements.txt requirements-dev.txt setup.py setup.cfg tools/generate_interfaces.py
	@$(PYTHON) -c 'import sys; v = sys.version_info[:2]; sys.exit(0 if (3, 10) <= v <= (3, 12) else "uncal_localizer needs Python 3.10-3.12 (ROS 2 Jazzy wheels); found %d.%d: set PYTHON=python3.x" % v)'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements-dev.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(PY) tools/generate_interfaces.py $(PY)
	@touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

demo: $(STAMP)
	$(PY) -m uncal_localizer.demo

bench: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -r bench/requirements.txt
	$(PY) -m bench

lint: $(STAMP)
	$(PY) -m pytest -m "flake8 or pep257"

clean:
	rm -rf $(VENV) build install log *.egg-info .pytest_cache .hypothesis
