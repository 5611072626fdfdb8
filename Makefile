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

bench: setup  ## MPE2 is only the speed reference; --no-deps keeps its pygame-ce away from pygame
	$(PY) -m pip install --quiet --no-deps "mpe2>=1.0"
	$(PY) scripts/benchmark.py

calibrate: setup
	$(PY) scripts/calibrate_structure.py

clean:
	rm -rf $(VENV) runs .pytest_cache
