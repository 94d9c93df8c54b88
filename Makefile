# mislab: two commands on a fresh machine -- `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TORCH_VERSION := 2.13.0
# Where pip finds the torch wheel. Empty (default): pip's configured index, which on the lab machine
# serves the CPU build from disk. On an ordinary machine whose pip reaches only PyPI, plain PyPI gives
# the multi-GB CUDA build; set TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu for the CPU one:
#   make test TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
TORCH_INDEX_URL ?=
TORCH_PIP_ARGS := $(if $(strip $(TORCH_INDEX_URL)),--index-url $(TORCH_INDEX_URL),)
# Test processes (pytest-xdist): one per core, at most 4 (each compiles the numba kernels it meets once,
# so more processes repeat that work). On the 2-core lab machine a cold-cache suite took 646 s in one
# process and 370 s in two. TEST_WORKERS=0: one process, no xdist.
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); if [ $$n -gt 4 ]; then n=4; fi; echo $$n)

.PHONY: demo test bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	# torch first, pinned (CPU build; see TORCH_INDEX_URL above), then the project.
	$(PY) -m pip install torch==$(TORCH_VERSION) $(TORCH_PIP_ARGS)
	$(PY) -m pip install -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m mislab run configs/default.yaml --out runs/demo --overwrite
	$(PY) -m mislab report runs/demo --out runs/demo/report

test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS)

bench: $(STAMP)
	$(PY) scripts/bench_estimators.py

clean-venv:
	rm -rf $(VENV)
