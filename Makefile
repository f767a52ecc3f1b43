# Two commands do all the set-up on a fresh machine: `make run` (the main job) and
# `make test` (the test suite). Both create the virtual environment first.
VENV ?= .venv
PY := $(VENV)/bin/python
EXTRAS := dev,data,services,train

.PHONY: install run test test-fast lint format databases bench proto clean \
	install-clients clients web node-client view

$(VENV)/.installed: pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[$(EXTRAS)]'
	touch $@

install: $(VENV)/.installed

# The main job: the retriever and the controller as local processes on the embedded
# default store (the committed databases), a character driven on the scripted demo course
# (walk, turn, run, stop, zombie, cartwheel, walk), its summary printed, both stopped.
# It serves the shipped model (models/racon, physics); CHECKPOINT=path serves another
# policy. Every frame says which policy, or `kinematic` where none is served.
run: install
	$(VENV)/bin/racon db list
	$(VENV)/bin/racon up --drive demo $(if $(CHECKPOINT),--checkpoint $(CHECKPOINT))

test: install clients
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

# The clients (docs/clients.md): the Python clients package (clients/python), the web
# viewer's bundle (clients/web/dist, esbuild) and the Node client (clients/node/dist, tsc).
# `npm ci` installs exactly the committed lockfiles; the builds after it need no network.
# Without npm the two JavaScript builds are skipped, and so are their tests.
WEB_SRC := $(wildcard clients/web/src/*) clients/web/build.mjs clients/web/tsconfig.json
NODE_SRC := $(wildcard clients/node/src/*.ts) clients/node/tsconfig.json proto/racon/v1/controller.proto

$(VENV)/.clients-installed: $(VENV)/.installed clients/python/pyproject.toml
	$(PY) -m pip install -q -e clients/python
	touch $@

install-clients: $(VENV)/.clients-installed

clients/web/node_modules/.package-lock.json: clients/web/package-lock.json
	cd clients/web && npm ci --no-audit --no-fund

clients/web/dist/index.html: clients/web/node_modules/.package-lock.json $(WEB_SRC)
	cd clients/web && npm run build

clients/node/node_modules/.package-lock.json: clients/node/package-lock.json
	cd clients/node && npm ci --no-audit --no-fund

clients/node/dist/drive.js: clients/node/node_modules/.package-lock.json $(NODE_SRC)
	cd clients/node && npm run build

web:
	@if command -v npm >/dev/null 2>&1; then $(MAKE) --no-print-directory clients/web/dist/index.html; \
	else echo "npm not found: the web viewer is not built"; fi

node-client:
	@if command -v npm >/dev/null 2>&1; then $(MAKE) --no-print-directory clients/node/dist/drive.js; \
	else echo "npm not found: the Node client is not built"; fi

clients: install-clients web node-client

# The viewer in one command: the retriever and the controller (racon up), then the gateway;
# it prints the URL to open (http://127.0.0.1:8090/). Ctrl-C stops all three.
view: install clients
	$(VENV)/bin/racon view --up $(if $(CHECKPOINT),--checkpoint $(CHECKPOINT))

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
