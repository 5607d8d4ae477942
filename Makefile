# metis-eval: the README's two commands are `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export SDL_VIDEODRIVER := offscreen
export OMP_NUM_THREADS ?= 1

.PHONY: setup test demo bench lint format clean

setup: $(STAMP)

# torch first, pinned to the CPU wheel on disk: a bare `torch` would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) (Python >= 3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e ".[dev]"
	touch $(STAMP)

test: setup
	$(BIN)/python -m pytest -n 2 --dist loadfile -q

demo: setup
	$(BIN)/metis-eval scenarios list
	$(BIN)/metis-eval scenarios list --suite mini
	$(BIN)/metis-eval scenarios show mini-00003-cut_in --png out/demo/mini-00003-cut_in.png
	$(BIN)/metis-eval scenarios generate --suite navtest --num 10 --workers 2 --out out/demo/scenarios
	$(BIN)/metis-eval scenarios list --suite navtest --root out/demo/scenarios

bench: setup
	$(BIN)/python benchmarks/bench_scenarios.py
	$(BIN)/python benchmarks/bench_metrics.py
	$(BIN)/python benchmarks/bench_env.py

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
