# The two commands of the README: `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out

.PHONY: run experiments test lint typecheck pytest sysdeps mutation clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(VENV)/.runtime: $(BIN)/python pyproject.toml requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

$(VENV)/.dev: $(VENV)/.runtime requirements-dev.lock
	$(BIN)/python -m pip install --quiet --no-deps -r requirements-dev.lock
	touch $@

$(VENV)/.mutation: $(VENV)/.dev requirements-mutation.lock
	$(BIN)/python -m pip install --quiet --no-deps -r requirements-mutation.lock
	touch $@

# Start the bench server on the default configuration (Ctrl-C stops it).
run: $(VENV)/.runtime
	$(BIN)/bench-server run --config configs/default.toml

# The paper's experiments on its ideal bench, the non-ideal bench's two, figures into $(OUT)/.
experiments: $(VENV)/.runtime
	$(BIN)/bench-server check-config configs/paper.toml
	$(BIN)/bench-server experiment friction --config configs/paper.toml --out $(OUT)
	$(BIN)/bench-server experiment friction-steps --config configs/paper.toml --out $(OUT)
	$(BIN)/bench-server experiment actuator --config configs/paper.toml --out $(OUT)
	$(BIN)/bench-server experiment ratios --config configs/paper.toml --out $(OUT)
	$(BIN)/bench-server experiment overlap-shift --config configs/paper.toml --out $(OUT)
	$(BIN)/bench-server sweep --config configs/paper.toml --param tau=150:400:10 --out $(OUT)/sweep
	$(BIN)/bench-server experiment drag --out $(OUT)
	$(BIN)/bench-server experiment park-lock --out $(OUT)

lint: $(VENV)/.dev
	$(BIN)/ruff check bench_server automation tests tools
	$(BIN)/ruff format --check bench_server automation tests tools

typecheck: $(VENV)/.dev
	$(BIN)/mypy

sysdeps:
	bash scripts/sysdeps.sh

pytest: $(VENV)/.dev sysdeps
	$(BIN)/pytest --durations=15

test: lint typecheck pytest

# Mutation check of plant/, plc/, ecu/, core/ against their unit tests (docs/testing.md).
# Every mutant, except the kernel's two hot loops (cycle, run_cycles in plant/models/bench.py):
# those mutants numbered ...0 and ...5, one in five. MUTANTS='bench_server.*' runs all;
# MUTANTS='bench_server.plc*' one package. The report goes to mutants/report.json.
K := bench_server.plant.models.bench
MUTANTS ?= 'bench_server.plc*' 'bench_server.ecu*' 'bench_server.core*' \
	'bench_server.plant.[!m]*' 'bench_server.plant.models.[!b]*' \
	'$(K).x_record*' '$(K).x_pack*' '$(K).x_new_state*' \
	'$(K).x_cycle__mutmut_*[05]' '$(K).x_run_cycles__mutmut_*[05]'
mutation: $(VENV)/.mutation
	rm -rf mutants
	$(BIN)/python tools/mutation.py run --max-children 2 $(MUTANTS) > mutants.log 2>&1 || (tail -n 40 mutants.log; exit 1)
	$(BIN)/python tools/mutation.py report --json mutants/report.json

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis $(OUT) mutants mutants.log
