# Two commands on a fresh machine: `make demo` and `make test`. Both start with `make venv`.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: venv
	MPLBACKEND=Agg $(VENV)/bin/palletrack kinematics

test: venv
	MPLBACKEND=Agg $(VENV)/bin/python -m pytest -q

bench: venv
	$(VENV)/bin/python bench/tracker.py

clean:
	rm -rf $(VENV) out .pytest_cache
