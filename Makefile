# Quick start: `make demo` and `make test` each build .venv from scratch when it is missing.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test soak lint typecheck bench clean venv bytecode

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,dask]'
	@touch $(STAMP)

venv: $(STAMP)

# the project's bytecode, written even where PYTHONDONTWRITEBYTECODE is set (as on the CI
# machines): without it every `seeker` process the suite starts compiles ~120 modules again,
# 0.2 s of CPU each time; an edited file is recompiled here, or read from source as usual
SOURCES := drivers control planner sim tools tests benchmarks examples
bytecode: $(STAMP)
	@$(BIN)/python -m compileall -q $(SOURCES) > /dev/null

demo: $(STAMP) bytecode
	$(BIN)/python examples/demo.py

# two workers (the machine's two cores), each test file on one worker (--dist loadfile): a
# file's module fixtures, fixed ports (tests/test_docs_commands.py) and order stay its own
TEST_WORKERS ?= 2
SOAK_RUNS ?= 3

test: $(STAMP) bytecode
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

soak: $(STAMP) bytecode
	tests/soak.sh $(SOAK_RUNS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/seeker bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
	find $(SOURCES) -name __pycache__ -type d -prune -exec rm -rf {} +
