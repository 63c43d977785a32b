# Two commands on a fresh machine: `make demo` and `make test`. Both start with `make venv`.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-pythons bench bench-deps clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q -e '.[sim,plots,dev,ray,bags,kinect,live]'
	touch $(STAMP)

demo: venv
	MPLBACKEND=Agg $(VENV)/bin/palletrack reproduce --out out/demo

test: venv
	MPLBACKEND=Agg $(VENV)/bin/python -m pytest -q

# A venv per CPython 3.11/3.12/3.13 found (.venvs/), the fast tests on each; not part of CI.
# PYTHONS="3.13" PYTEST_ARGS="-q" make test-pythons: other interpreters / the whole suite.
test-pythons:
	tools/test-pythons.sh

bench: venv
	$(VENV)/bin/python bench/tracker.py

# Optional comparison dependencies for the benchmark: Open3D (pip extra "compare"), which
# needs Debian's libusb-1.0-0 to import.
bench-deps: venv
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
		echo "installing libusb-1.0-0 (needed by open3d)"; \
		apt-get install -y libusb-1.0-0 || { apt-get update && apt-get install -y libusb-1.0-0; }; \
	fi
	$(VENV)/bin/python -m pip install -q -e '.[sim,plots,dev,ray,bags,kinect,compare]'

clean:
	rm -rf $(VENV) .venvs out .pytest_cache
