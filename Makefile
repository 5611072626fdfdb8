# One local virtualenv for everything; every target creates it on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Extra pip arguments for torch, e.g. TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"
TORCH_PIP_ARGS ?=
export SDL_VIDEODRIVER ?= dummy

.PHONY: setup demo test bench calibrate lint train clean

setup: $(VENV)/.installed

# torch first, pinned to the CPU build: otherwise stable-baselines3 pulls a multi-GB CUDA build.
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0 $(TORCH_PIP_ARGS)
	$(PY) -m pip install --quiet -e ".[rl,viz,dev]"
	touch $@

demo: setup  ## the paper's passage scenario with the MPC baseline: metrics, video, plots in runs/demo
	$(PY) scripts/evaluate.py --policy mpc --scenario paper_passage --episodes 1 --seed 0 --out runs/demo --video

test: setup
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check .

# The speed references: MPE2 (needs scipy) and VMAS (needs gym's spaces), installed --no-deps so that
# MPE2's pygame-ce cannot replace pygame and VMAS cannot pull another torch.
BENCH_REFS := "mpe2>=1.2" "vmas>=1.4" "gym==0.26.2" gym-notices six
bench: setup  ## speed rows are ratios against references measured in the same run (a few minutes)
	$(PY) -m pip install --quiet scipy
	$(PY) -m pip install --quiet --no-deps $(BENCH_REFS)
	OMP_NUM_THREADS=1 $(PY) scripts/benchmark.py

calibrate: setup
	$(PY) scripts/calibrate_structure.py

clean:
	rm -rf $(VENV) runs .pytest_cache
