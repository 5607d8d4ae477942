# metis-eval: the README's two commands are `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export SDL_VIDEODRIVER := offscreen
export OMP_NUM_THREADS ?= 1

.PHONY: setup test demo bench checkpoint ablation real-logs lint format clean docs

setup: $(STAMP)

# torch first, pinned to the CPU wheel on disk: a bare `torch` would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) (Python >= 3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e ".[dev]"
	touch $(STAMP)

# --durations=15: every run shows where the test time goes (the suite aims at 5 minutes on 2 cores).
test: setup
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q --durations=15

# The main job: the shipped Metis checkpoint and the baselines on the shipped suites (mini and
# town-mini, on the CARLA towns) in both modes, the leaderboard (markdown on stdout, HTML
# report), and GIFs of one Metis scene of each suite; then urban navigation: the walking Metis and
# the walking baselines on citywalk-mini (CityWalker's table, closed-loop walks), one walk re-scored.
DEMO_OUT := out/demo
demo: setup
	$(BIN)/metis-eval leaderboard configs/demo.toml --out $(DEMO_OUT)
	$(BIN)/metis-eval replay $(DEMO_OUT)/Metis_tiny/recordings/mini-00003-cut_in.closed-loop.mcap \
		--rescore --render $(DEMO_OUT)/mini-00003-cut_in.gif
	$(BIN)/metis-eval replay $(DEMO_OUT)/Metis_tiny/recordings/town-mini-00013-crossing.closed-loop.mcap \
		--rescore --render $(DEMO_OUT)/town-mini-00013-crossing.gif
	$(BIN)/metis-eval leaderboard configs/demo_walk.toml --out $(DEMO_OUT)-walk
	$(BIN)/metis-eval replay \
		$(DEMO_OUT)-walk/Metis_tiny__walking_/recordings/citywalk-mini-00002-walk_crossing.closed-loop.mcap \
		--rescore
	@echo "report: $(DEMO_OUT)/leaderboard.html   animations: $(DEMO_OUT)/mini-00003-cut_in.gif" \
		"$(DEMO_OUT)/town-mini-00013-crossing.gif   walking: $(DEMO_OUT)-walk/leaderboard.md"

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
# navtrain scenes, clips with two recovery starts per logged start, then codec + MoT training.
# About 1 h 30 min on 2 cores (README, "The shipped checkpoint"); not part of CI.
CHECKPOINT_SCENES ?= 1000
CHECKPOINT_STEPS ?= 6500
checkpoint: setup
	$(BIN)/metis-eval scenarios generate --suite navtrain --num $(CHECKPOINT_SCENES) --workers 2
	$(BIN)/metis-eval train --preset tiny --suite navtrain --mask asymmetric --steps $(CHECKPOINT_STEPS) \
		--recovery-starts 2 --seed 0 --workers 2 --threads 2 --out agents/metis/default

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
