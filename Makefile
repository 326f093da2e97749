# ddenrich: the two commands of the README, and a few helpers.
#   make demo   run the default job on configs/pillow.toml (creates .venv on first use)
#   make test   run the whole test suite (creates .venv on first use)
VENV   ?= .venv
SCENE  ?= configs/pillow.toml
PYTEST ?=

STAMP := $(VENV)/.installed

.PHONY: demo test venv bench clean-venv

demo: $(STAMP)
	$(VENV)/bin/ddenrich run $(SCENE)

test: $(STAMP)
	$(VENV)/bin/python -m pytest $(PYTEST)

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt tools/bootstrap.sh
	VENV=$(abspath $(VENV)) tools/bootstrap.sh
	touch $@

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(VENV)/bin/python $$b || exit 1; done

clean-venv:
	rm -rf $(VENV)
