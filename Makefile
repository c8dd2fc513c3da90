# The two commands of the README: `make demo` and `make test` (each sets up first).
.PHONY: setup demo test
VENV := .venv/bin

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/trackagent track 48 --save runs/demo_seq48.rrd --overwrite

test: setup
	$(VENV)/lint-imports --no-cache
	$(VENV)/python -m pytest -q
