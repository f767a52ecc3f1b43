# Two commands do all the set-up on a fresh machine: `make run` (the main job) and
# `make test` (the test suite). Both create the virtual environment first.
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS := dev,data,services,train

.PHONY: install run test test-fast lint format databases bench proto clean

$(VENV)/.installed: pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[$(EXTRAS)]'
	touch $@

install: $(VENV)/.installed

# The main job: the retriever and the controller as local processes on the embedded
# default store (the committed databases), a character driven on the scripted demo course
# (walk, turn, run, stop, zombie, cartwheel, walk), its summary printed, both stopped.
# CHECKPOINT=path serves a trained policy (physics); without one the character plays the
# retrieved references kinematically, and every frame says so.
run: install
	$(VENV)/bin/racon db list
	$(VENV)/bin/racon up --drive demo $(if $(CHECKPOINT),--checkpoint $(CHECKPOINT))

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

# Regenerate the protobuf/gRPC modules (src/racon/api/v1) from proto/racon/v1/*.proto.
proto: install
	$(PY) -m racon.api.generate

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
