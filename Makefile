# Two-command quick start: `make run` and `make test` set up .venv when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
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
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) scripts/bench_sim.py
	$(PY) scripts/bench_matcher.py
	$(PY) scripts/bench_ekf.py
	$(PY) scripts/bench_graph.py

montecarlo: $(STAMP) replay
	$(PY) scripts/mc_compare.py --seeds 20 --workers 2
	$(PY) scripts/mc_map_error.py --seeds 3 --workers 2
	$(PY) scripts/mc_matcher.py --seeds 5 --workers 2

# Every estimator and the plain GTSAM loop at held-out GNSS fixes: the vehicle scenario
# (20 seeds: clean, outliers, an outage) and GTSAM's recorded KITTI drive.
replay: $(STAMP)
	$(PY) scripts/bench_replay.py --seeds 20 --workers 2

clean:
	rm -rf runs .pytest_cache
