# Set-up and the two front-door commands. Everything installs into .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Where no NVIDIA driver is present, install the CPU build of torch first, so that
# resolving flinn's "torch>=2.1" installs nothing more (no CUDA download).
# Override with: make TORCH_SPEC='torch==X.Y' ...
TORCH_SPEC ?= torch==2.13.0

.PHONY: reproduce test bench lint clean-venv

$(BIN)/flinn: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -c "import torch" 2>/dev/null || \
	  { command -v nvidia-smi >/dev/null 2>&1 && $(BIN)/pip install "torch>=2.1" || $(BIN)/pip install "$(TORCH_SPEC)"; }
	$(BIN)/pip install -e ".[dev]"
	touch $(BIN)/flinn

# The main job: the paper's C1 study on the quick budget (a few minutes on 2 CPU cores).
reproduce: $(BIN)/flinn
	$(BIN)/flinn reproduce c1 --budget quick

test: $(BIN)/flinn
	$(BIN)/python -m pytest

bench: $(BIN)/flinn
	$(BIN)/python benchmarks/bench_simulate.py
	$(BIN)/python benchmarks/bench_predict.py

lint: $(BIN)/flinn
	$(BIN)/ruff check src tests benchmarks

clean-venv:
	rm -rf $(VENV)
