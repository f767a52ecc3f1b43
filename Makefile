# Two commands do all the set-up on a fresh machine: `make run` (the main job) and
# `make test` (the test suite). Both create the virtual environment first.
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS := dev,data,services,train

.PHONY: install run test test-fast lint format databases bench clean

$(VENV)/.installed: pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[$(EXTRAS)]'
	touch $@

install: $(VENV)/.installed

# The main job. Until the services exist (retriever, controller) it checks the default
# databases and prints their summary.
run: install
	$(VENV)/bin/racon db list
	$(VENV)/bin/racon db inspect locomotion

test: install
	$(PY) -m pytest

test-fast: install
	$(PY) -m pytest -m "not slow and not e2e"

lint: install
	$(VENV)/bin/ruff check src tests benchmarks

format: install
	$(VENV)/bin/ruff format src tests benchmarks

# Rebuild the committed default databases (needs ../shared/data/mocap) and, from the
# Bandai data, the non-commercial ones in the user cache.
databases: install
	$(VENV)/bin/racon db build --defaults

bench: install
	$(PY) benchmarks/bandai_build.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
