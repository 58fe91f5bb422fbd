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

# Two pytest workers, one file each at a time (the module fixtures are recorded once), one thread each:
# most of the suite is single-threaded (command-line starts importing LeRobot, MuJoCo, tracking), and two
# 2-thread torch jobs on two cores slow each other several times over (benchmarks/RESULTS.md).
TEST_WORKERS ?= 2
test: setup
	.venv/bin/ruff check .
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests

lint: setup
	.venv/bin/ruff check .

bench: setup
	bash benchmarks/run_all.sh

bench-metaworld: setup
	bash benchmarks/metaworld.sh

bench-xarm-axes: setup
	bash benchmarks/xarm_axes.sh
