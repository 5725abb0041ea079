# Two-command quick start: `make run` and `make test` set up .venv when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# pytest-xdist workers of `make test` (CI's machine has 2 cores).
TEST_WORKERS ?= 2
CV2_HEADLESS := opencv-python-headless==5.1.0.95

.PHONY: setup run test bench montecarlo replay clean

setup: $(STAMP)

# The stamp depends on the lock and project files, so a changed pin reinstalls.
$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --force-reinstall --no-deps $(CV2_HEADLESS)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

RUN := runs/paper-seed0

# The main job on the paper scenario: simulate, then the EKF without MLLA (IMU + VO with
# the VO calibration states), the EKF with MLLA and the factor graph with MLLA (results
# under $(RUN)-*/), and their figures against the ground truth ($(RUN)-figures/).
run: $(STAMP)
	$(VENV)/bin/mlla simulate --config configs/paper.yaml --seed 0 --out $(RUN) --force
	$(VENV)/bin/mlla ekf $(RUN) --config configs/paper.yaml --mlla off --out $(RUN)-ekf-vins --force
	$(VENV)/bin/mlla ekf $(RUN) --config configs/paper.yaml --mlla on --out $(RUN)-ekf-mlla --force
	$(VENV)/bin/mlla online $(RUN) --config configs/paper.yaml --mlla absolute --out $(RUN)-graph-mlla --force
	$(VENV)/bin/mlla plot $(RUN) $(RUN)-ekf-vins $(RUN)-ekf-mlla $(RUN)-graph-mlla --out $(RUN)-figures --force

test: $(STAMP)
	$(PY) -m ruff check mlla_graph
	$(PY) -m mypy mlla_graph
	$(PY) -m pytest -q -n $(TEST_WORKERS) --durations=10

bench: $(STAMP)
	$(PY) scripts/bench_sim.py
	$(PY) scripts/bench_matcher.py
	$(PY) scripts/bench_ekf.py
	$(PY) scripts/bench_graph.py

MLLA := $(VENV)/bin/mlla
MC_TABLE3 := $(MLLA) montecarlo --runs 100 --workers 2 --out runs/mc-table3
MC_SWEEP := $(MLLA) sweep --config configs/map_error.yaml --param orbital_map.sigma_m \
	--values 0.1,0.25,0.5,1,1.5,2,3 --runs 3 --estimators ekf+mlla graph+mlla-absolute --workers 2 --out runs/mc-map-error

# The paper's Table 3 over 100 seeds and the map-error sweep (Fig. 16), each into a results
# database (a rerun keeps the finished runs), reported (table.md, figures) and copied into
# RESULTS.md; then the matcher's accuracy.
montecarlo: $(STAMP) replay
	$(MC_TABLE3)
	$(MLLA) report runs/mc-table3
	$(PY) scripts/mc_results.py "Table 3: VINS/SLAM vs. + MLLA" runs/mc-table3 "$(MC_TABLE3)" "$(MLLA) report runs/mc-table3"
	$(MC_SWEEP)
	$(MLLA) report runs/mc-map-error
	$(PY) scripts/mc_results.py "Map-error sensitivity" runs/mc-map-error "$(MC_SWEEP)" "$(MLLA) report runs/mc-map-error"
	$(PY) scripts/mc_matcher.py --seeds 5 --workers 2

# Every estimator and the plain GTSAM loop at held-out GNSS fixes: the vehicle scenario
# (20 seeds: clean, outliers, an outage) and GTSAM's recorded KITTI drive.
replay: $(STAMP)
	$(PY) scripts/bench_replay.py --seeds 20 --workers 2

clean:
	rm -rf runs .pytest_cache
