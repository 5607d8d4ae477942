# metis-eval: the README's two commands are `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
BASE_STAMP := $(VENV)/.installed-base
STAMP := $(VENV)/.installed
export SDL_VIDEODRIVER := offscreen
export OMP_NUM_THREADS ?= 1

.PHONY: setup setup-base test demo bench checkpoint ablation real-logs lint format clean docs

# Two installs into one .venv. `setup-base` (what `make demo` needs): torch and this package with
# its runtime dependencies only, about 1.4 GB. `setup` (what `make test`, `lint`, `bench` and the
# rest need): that plus the dev extra (pytest, Ray, py123d for the towns, selenium, the
# documentation tools), about 3 GB. A `make test` after `make demo` adds the dev extra on top.
setup-base: $(BASE_STAMP)
setup: $(STAMP)

# torch first, pinned to the CPU wheel on disk: a bare `torch` would pull a multi-GB CUDA build.
$(BASE_STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) (Python >= 3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e .
	touch $(BASE_STAMP)

$(STAMP): $(BASE_STAMP)
	$(BIN)/pip install -e ".[dev]"
	touch $(STAMP)

# --durations=15: every run shows where the test time goes (the suite aims at 6 minutes on 2 cores).
# Bytecode is written even where PYTHONDONTWRITEBYTECODE is set (an empty value turns it off): the
# suite starts many fresh Python processes (CLI runs, fork servers, Ray workers, training ranks),
# and without `__pycache__` each compiles the project's modules again (about 0.1 s each), and
# each pytest worker its assertion-rewritten tests (collection 11.9 -> 8.5 s; docs/benchmarks.md).
test: setup
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -n 2 --dist loadgroup -q --durations=15

# The main job, about 40 s on 2 cores after the install (docs/benchmarks.md), its first
# table after about 15 s: the shipped Metis checkpoint, constant velocity and PDM-Closed in closed
# loop on 4 mini scenes (markdown on stdout, HTML report, an MCAP recording per scene), one Metis
# scene re-scored from its recording and drawn, then urban navigation: the walking Metis and two
# walking baselines on 5 citywalk-mini walks (on the CARLA towns; CityWalker's open loop and
# closed-loop walks), one walk re-scored. A re-score that differs in any value fails the demo.
# `make demo` installs without the dev extra (no test tooling, no py123d). The full tables (both
# modes on all of mini and town-mini, all 30 walks): configs/demo_full.toml, demo_walk_full.toml.
DEMO_OUT := out/demo
demo: setup-base
	$(BIN)/metis-eval leaderboard configs/demo.toml --out $(DEMO_OUT)
	$(BIN)/metis-eval replay $(DEMO_OUT)/Metis_tiny/recordings/mini-00003-cut_in.closed-loop.mcap \
		--rescore --render $(DEMO_OUT)/mini-00003-cut_in.png
	$(BIN)/metis-eval leaderboard configs/demo_walk.toml --out $(DEMO_OUT)-walk
	$(BIN)/metis-eval replay \
		$(DEMO_OUT)-walk/Metis_tiny__walking_/recordings/citywalk-mini-00002-walk_crossing.closed-loop.mcap \
		--rescore
	@echo "reports: $(DEMO_OUT)/leaderboard.html $(DEMO_OUT)-walk/leaderboard.html" \
		"  picture: $(DEMO_OUT)/mini-00003-cut_in.png"

bench: setup
	$(BIN)/python benchmarks/bench_scenarios.py
	$(BIN)/python benchmarks/bench_metrics.py
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_traffic.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_metis.py
	$(BIN)/python benchmarks/bench_recording.py
	$(BIN)/python benchmarks/bench_runs.py

# Rebuilds the shipped Metis checkpoint (agents/metis/default) from scratch: deterministic
# navtrain and town-train scenes, clips with two recovery starts per logged start, then codec +
# MoT training on the mixture. About 67 min on 2 cores (docs/metis.md, "The shipped
# checkpoint"); not part of CI. CHECKPOINT_OUT writes it elsewhere (to compare before replacing).
CHECKPOINT_SCENES ?= 600
CHECKPOINT_TOWN_SCENES ?= 200
CHECKPOINT_STEPS ?= 6500
CHECKPOINT_OUT ?= agents/metis/default
checkpoint: setup
	$(BIN)/metis-eval scenarios generate --suite navtrain --num $(CHECKPOINT_SCENES) --workers 2
	$(BIN)/metis-eval scenarios generate --suite town-train --num $(CHECKPOINT_TOWN_SCENES) --workers 2
	$(BIN)/metis-eval train --preset tiny --suite navtrain:$(CHECKPOINT_SCENES) \
		--suite town-train:$(CHECKPOINT_TOWN_SCENES) --mask asymmetric --steps $(CHECKPOINT_STEPS) \
		--recovery-starts 2 --seed 0 --workers 2 --threads 2 --out $(CHECKPOINT_OUT)

# The paper's ablations on this benchmark (configs/ablation.toml): seven variants trained on one
# budget, scored on navtest, each paired with the default. About 85 minutes on 2 cores; stop it
# at any point and run it again to continue. `--quick` (the same on mini) runs in `make test`.
ablation: setup
	$(BIN)/metis-eval ablation configs/ablation.toml

# Real driving logs: the samples of ../shared/data/real (Argoverse 2 sensor through py123d's
# conversion, AV2 motion forecasting, nuScenes through ScenarioNet) imported into three suites
# under $METIS_EVAL_DATA, then the README's two real-log leaderboards. REAL= points elsewhere.
REAL ?= ../shared/data/real
real-logs: setup
	$(BIN)/metis-eval scenarios import $(REAL)/av2-sensor --format py123d --convert av2-sensor --suite real-av2 --workers 2
	$(BIN)/metis-eval scenarios import $(REAL)/av2-motion-forecasting --format av2-forecasting --suite real-av2mf
	$(BIN)/metis-eval scenarios import $(REAL)/scenarionet-nuscenes --format scenarionet --suite real-nuscenes --workers 2
	$(BIN)/metis-eval leaderboard configs/real_logs.toml --out runs/real-logs
	$(BIN)/metis-eval leaderboard configs/real_logs_two_stage.toml --out runs/real-logs-two-stage

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache

# The documentation site (mkdocs.yml, docs/) into site/; --strict: a broken link, a page missing
# from the nav or a docstring warning fails the build (tests/test_docs.py builds it the same way).
docs: setup
	$(BIN)/mkdocs build --strict --site-dir site
