# Set-up and the two front-door commands. Everything installs into .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Where no NVIDIA driver is present, install the CPU build of torch first, so that
# resolving flinn's "torch>=2.1" installs nothing more (no CUDA download). The CPU build is
# a local version (+cpu) that PyPI does not carry: pip takes it from a local wheel folder
# where one is configured (find-links), else from PyTorch's CPU index.
# Override with: make TORCH_SPEC='torch==X.Y+cpu' ...
TORCH_SPEC ?= torch==2.13.0+cpu
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu

.PHONY: reproduce test bench lint clean-venv

$(BIN)/flinn: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -c "import torch" 2>/dev/null || \
	  { command -v nvidia-smi >/dev/null 2>&1 && $(BIN)/pip install "torch>=2.1" || \
	    $(BIN)/pip install "$(TORCH_SPEC)" || \
	    $(BIN)/pip install --index-url "$(TORCH_CPU_INDEX)" "$(TORCH_SPEC)"; }
	$(BIN)/pip install -e ".[dev]"
	touch $(BIN)/flinn

# The main job: the paper's C1 study on the quick budget, a smoke test whose studies run side by
# side, one process per core (--jobs). About 830-890 s of CPU: 641 s wall with 2 jobs with one
# core partly busy (load 1.3-3), 60 minutes on the shared machine at load 17-20 (the timings:
# benchmarks/RESULTS.md section 12).
reproduce: $(BIN)/flinn
	$(BIN)/flinn reproduce c1 --budget quick

test: $(BIN)/flinn
	$(BIN)/python -m pytest

# Speed benchmarks (print, assert nothing; about 15 minutes on 2 busy cores, numbers and
# their history in benchmarks/RESULTS.md): the training step against a same-run matmul,
# parallel vs sequential Algorithm 1 at m = 100, prediction time and memory against log
# length, simulation (a 60 s trajectory, the batched C2 set), the analytic baseline on C3,
# the exported controller's latency, SINDYc's fit against pysindy's own, and time to
# accuracy (TrainConfig() against the C1 recipe, 4 minutes each).
bench: $(BIN)/flinn
	$(BIN)/python benchmarks/bench_step.py
	$(BIN)/python benchmarks/bench_predict.py --windows 100 --repeats 3
	$(BIN)/python benchmarks/bench_long_predict.py --lengths 2000 8000 60000
	$(BIN)/python benchmarks/bench_simulate.py
	$(BIN)/python benchmarks/bench_baseline.py
	$(BIN)/python benchmarks/bench_export.py
	$(BIN)/python benchmarks/bench_peers.py
	$(BIN)/python benchmarks/bench_time_to_accuracy.py --system c1 --max-minutes 4

lint: $(BIN)/flinn
	$(BIN)/ruff check src tests benchmarks

clean-venv:
	rm -rf $(VENV)
