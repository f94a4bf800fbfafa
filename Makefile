# One command for the main job, one for the tests; both make .venv when it is missing.
PYTHON ?= $(shell tools/pick-python)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-system test-all lint bench test-socketcan clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

# Every node is a Python process: its modules compiled to bytecode once here start each of them a
# fifth of a second sooner, also where PYTHONDONTWRITEBYTECODE keeps Python from caching them itself.
BYTECODE := $(BIN)/python -m compileall -q hil firmware_models

demo: $(STAMP)
	$(BYTECODE)
	$(BIN)/hil demo

# The suite in two lanes: `make test` (lint, types and every test but the system lane's, a few minutes)
# and `make test-system` (tests marked slow: whole systems, conformance runs, findings and kills, each
# seconds to a minute of wall time). CI runs both; `make test-all` is the two in a row.
test: $(STAMP)
	$(BIN)/python -m ruff check .
	$(BIN)/python -m mypy
	$(BYTECODE)
	$(BIN)/python -m pytest -q -m "not slow"

test-system: $(STAMP)
	$(BYTECODE)
	$(BIN)/python -m pytest -q -m slow

test-all: test test-system

bench: $(STAMP)
	for b in bus memory drive plant card system wake_floor uniq; do $(BIN)/python bench/$$b.py || exit 1; done

# The socketcan lane on a real kernel CAN stack (vcan0 in a QEMU guest, see docs/socketcan.md); -v -rA list every check.
test-socketcan: $(STAMP)
	tools/vcan-guest.sh -- $(abspath $(BIN))/python -m pytest -v -rA -m socketcan tests

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
