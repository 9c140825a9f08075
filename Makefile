# The two commands of the README: `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out

.PHONY: run test lint typecheck pytest clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(VENV)/.runtime: $(BIN)/python pyproject.toml requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

$(VENV)/.dev: $(VENV)/.runtime requirements-dev.lock
	$(BIN)/python -m pip install --quiet --no-deps -r requirements-dev.lock
	touch $@

# The bench server itself arrives with the runtime issue; until then `run` validates the
# default configuration and runs the experiments of the paper into $(OUT)/.
run: $(VENV)/.runtime
	$(BIN)/bench-server check-config configs/bench.toml
	$(BIN)/bench-server experiment friction --config configs/bench.toml --out $(OUT)
	$(BIN)/bench-server experiment friction-steps --config configs/bench.toml --out $(OUT)
	$(BIN)/bench-server experiment actuator --config configs/bench.toml --out $(OUT)
	$(BIN)/bench-server experiment ratios --config configs/bench.toml --out $(OUT)
	$(BIN)/bench-server experiment overlap-shift --config configs/bench.toml --out $(OUT)

lint: $(VENV)/.dev
	$(BIN)/ruff check bench_server tests
	$(BIN)/ruff format --check bench_server tests

typecheck: $(VENV)/.dev
	$(BIN)/mypy

pytest: $(VENV)/.dev
	$(BIN)/pytest

test: lint typecheck pytest

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis $(OUT)
