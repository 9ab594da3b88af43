# The two commands: `make demo` and `make test`. Both set up a fresh machine first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=

.PHONY: demo test test-unit test-integration test-compose test-compose-v2 bench setup system-deps clean

setup: system-deps $(STAMP)

system-deps:
	@bash scripts/system-deps.sh

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(BIN)/wayguide demo $(ARGS)

test: setup
	$(BIN)/python -m pytest -q -ra tests $(ARGS)

test-unit: setup
	$(BIN)/python -m pytest -q tests/unit

test-integration: setup
	$(BIN)/python -m pytest -q tests/integration

test-compose: setup
	$(BIN)/python -m pytest -q tests/compose

# The compose tests under Docker Compose v2 (Debian trixie's package, fetched by apt into .build/tools).
test-compose-v2: setup
	WAYGUIDE_COMPOSE="$$(bash docker/get-compose-v2.sh)" $(BIN)/python -m pytest -q tests/compose

bench: setup
	$(BIN)/python bench/transport.py
	$(BIN)/python bench/odometry.py
	$(BIN)/python bench/obstacles.py
	$(BIN)/python bench/crossroad.py
	$(BIN)/python bench/voice.py

clean:
	rm -rf $(VENV) out results
