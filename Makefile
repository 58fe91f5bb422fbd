# Quick start: `make demo` (the main job end to end, offline, on the CPU) and `make test`.
SHELL := /bin/bash
PY := .venv/bin/python
export MUJOCO_GL ?= egl
export HF_HUB_OFFLINE ?= 1
export TOKENIZERS_PARALLELISM ?= false
DEMO_DIR ?= outputs/demo

.PHONY: setup demo test lint bench bench-metaworld bench-xarm-axes
setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) examples/demo.py --output_dir=$(DEMO_DIR)

test: setup
	.venv/bin/ruff check .
	$(PY) -m pytest -q tests

lint: setup
	.venv/bin/ruff check .

bench: setup
	bash benchmarks/run_all.sh

bench-metaworld: setup
	bash benchmarks/metaworld.sh

bench-xarm-axes: setup
	bash benchmarks/xarm_axes.sh
