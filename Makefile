# The two commands of the README: `make demo` and `make test` (each sets up first).
.PHONY: setup demo test
VENV := .venv/bin

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/trackagent track 48 --save runs/demo_seq48.rrd --overwrite

# pytest-xdist: one worker per core (TEST_WORKERS=0 runs in this process), a test file per
# worker at a time (its module fixtures are built once).
TEST_WORKERS ?= auto

test: setup
	$(VENV)/lint-imports --no-cache
	$(VENV)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile
