# Set-up and the two front-door commands. Everything installs into .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Where no NVIDIA driver is present, install the CPU build of torch first, so that
# resolving flinn's "torch>=2.1" installs nothing more (no CUDA download).
# Override with: make TORCH_SPEC='torch==X.Y' ...
TORCH_SPEC ?= torch==2.13.0

.PHONY: demo test bench lint clean-venv

$(BIN)/flinn: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -c "import torch" 2>/dev/null || \
	  { command -v nvidia-smi >/dev/null 2>&1 && $(BIN)/pip install "torch>=2.1" || $(BIN)/pip install "$(TORCH_SPEC)"; }
	$(BIN)/pip install -e ".[dev]"
	touch $(BIN)/flinn

demo: $(BIN)/flinn
	$(BIN)/flinn demo

test: $(BIN)/flinn
	$(BIN)/python -m pytest

bench: $(BIN)/flinn
	$(BIN)/python benchmarks/bench_simulate.py

lint: $(BIN)/flinn
	$(BIN)/ruff check src tests benchmarks

clean-venv:
	rm -rf $(VENV)
