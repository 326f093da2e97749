# ddenrich: the two commands of the README, and a few helpers.
#   make demo            run the default job on configs/pillow.toml (creates .venv on first use)
#   make test            run the whole test suite (creates .venv on first use)
#   make test-fast       the tests that need neither DOLFINx nor gmsh (not marked fenics, slow
#                        or mpi), with both blocked so that a test lacking its mark fails
#   make lint            ruff check . (pyflakes, import order, line length; [tool.ruff] in pyproject.toml)
#   make test-dispatch   tests/runtime and tests/descriptors again with numpy's AVX-512 kernels
#                        off and OpenBLAS on another core type (tools/cpu_dispatch.py; CI runs it)
VENV   ?= .venv
SCENE  ?= configs/pillow.toml
PYTEST ?=

STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-dispatch lint venv bench clean-venv

demo: $(STAMP)
	$(VENV)/bin/ddenrich run $(SCENE)

test: $(STAMP)
	$(VENV)/bin/python -m pytest $(PYTEST)

test-fast: $(STAMP)
	DDENRICH_TEST_FAST=1 PYTHONPATH=$(CURDIR)/tests/fast_guard$${PYTHONPATH:+:$$PYTHONPATH} \
		$(VENV)/bin/python -m pytest -m "not fenics and not slow and not mpi" $(PYTEST)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test-dispatch: $(STAMP)
	dispatch=$$($(VENV)/bin/python tools/cpu_dispatch.py) && \
	env $$dispatch $(VENV)/bin/python tools/cpu_dispatch.py --check && \
	env $$dispatch $(VENV)/bin/python -m pytest tests/runtime tests/descriptors $(PYTEST)

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt tools/bootstrap.sh
	VENV=$(abspath $(VENV)) tools/bootstrap.sh
	touch $@

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(VENV)/bin/python $$b || exit 1; done

clean-venv:
	rm -rf $(VENV)
