# One local virtualenv for everything; every target creates it on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Extra pip arguments for torch, e.g. TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"
TORCH_PIP_ARGS ?=
TORCH_VERSION ?= 2.13.0
# The RL clients (Ray RLlib, BenchMARL) live in their own virtualenv: ray pins gymnasium 1.2.2.
CLIENTS_VENV ?= .venv-clients
CPY := $(CLIENTS_VENV)/bin/python
export SDL_VIDEODRIVER ?= dummy

.PHONY: setup setup-clients demo test test-clients bench calibrate lint train clean

setup: $(VENV)/.installed

# torch first, pinned to the CPU build: otherwise stable-baselines3 pulls a multi-GB CUDA build.
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==$(TORCH_VERSION) $(TORCH_PIP_ARGS)
	$(PY) -m pip install --quiet -e ".[rl,viz,dev]" torch==$(TORCH_VERSION)
	touch $@

setup-clients: $(CLIENTS_VENV)/.installed

# Same torch pin in the second step: otherwise torchvision (from benchmarl) pulls a newer CUDA torch.
$(CLIENTS_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(CLIENTS_VENV)
	$(CPY) -m pip install --quiet --upgrade pip
	$(CPY) -m pip install --quiet torch==$(TORCH_VERSION) $(TORCH_PIP_ARGS)
	$(CPY) -m pip install --quiet -e ".[rl,viz,dev,rllib,benchmarl]" torch==$(TORCH_VERSION)
	touch $@

demo: setup  ## the paper's passage scenario with the MPC baseline: metrics, video, plots in runs/demo
	$(PY) scripts/evaluate.py --policy mpc --scenario paper_passage --episodes 1 --seed 0 --out runs/demo --video

test: setup
	$(PY) -m pytest

# RLlib (local Ray), TorchRL and BenchMARL clients; one thread per torch process on small CPUs.
test-clients: setup-clients
	OMP_NUM_THREADS=1 $(CPY) -m pytest tests/test_rllib.py tests/test_torchrl.py tests/test_benchmarl.py

lint: setup
	$(VENV)/bin/ruff check .

# The speed references: MPE2 (needs scipy) and VMAS (needs gym's spaces), installed --no-deps so that
# MPE2's pygame-ce cannot replace pygame and VMAS cannot pull another torch.
BENCH_REFS := "mpe2>=1.2" "vmas>=1.4" "gym==0.26.2"
bench: setup  ## speed rows are ratios against references measured in the same run (a few minutes)
	$(PY) -m pip install --quiet scipy
	$(PY) -m pip install --quiet --no-deps $(BENCH_REFS)
	OMP_NUM_THREADS=1 $(PY) scripts/benchmark.py

calibrate: setup
	$(PY) scripts/calibrate_structure.py

clean:
	rm -rf $(VENV) $(CLIENTS_VENV) runs .pytest_cache
