# Quick start: `make run` flies the EMAV mission in simulation; `make test` runs the tests.
# Both create the virtual environment .venv and install the project into it first.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
# MAVProxy (the ground station of tests/test_mavlink.py) lives in its own folder: installed with --no-deps, since
# its opencv-python dependency would clash with opencv-python-headless; the test puts it on its subprocess's path.
MAVPROXY := $(VENV)/mavproxy/.installed-stamp

.PHONY: install run test test-tools test-sitl bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/executive run missions/emav_window.yaml

$(MAVPROXY): tests/tools/mavproxy.txt $(STAMP)
	$(BIN)/python -m pip install --quiet --upgrade --no-deps --target $(VENV)/mavproxy -r tests/tools/mavproxy.txt
	touch $(MAVPROXY)

test-tools: $(MAVPROXY)

test: $(STAMP) $(MAVPROXY)
	$(BIN)/python -m pytest -m "not sitl"

test-sitl: $(STAMP)
	$(BIN)/python -m pytest -m sitl

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
