# Two-command quick start: `make run` and `make test` set up .venv when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
CV2_HEADLESS := opencv-python-headless==5.1.0.95

.PHONY: setup run test bench clean

setup: $(STAMP)

# The stamp depends on the lock and project files, so a changed pin reinstalls.
$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --force-reinstall --no-deps $(CV2_HEADLESS)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/mlla simulate --config configs/paper.yaml --seed 0 --out runs/paper-seed0 --force

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) scripts/bench_sim.py

clean:
	rm -rf runs .pytest_cache
