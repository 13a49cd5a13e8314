# nearfield - developer entry points. Idempotent; tested on a bare Debian 12 (root, Python 3.11).
#
#   make setup     system packages (only missing ones) + .venv + editable install with [dev]
#   make test      fast test suite (pyproject addopts exclude `slow` tests), in TEST_JOBS
#                  pytest-xdist workers (default: the CPUs this process may use, at most 4)
#   make test-all  every test, slow ones included
#   make bench     run each bench/bench_*.py (they print ratios)
#   make demo      python -m nearfield.app.demo
#   make clean     remove build/test leftovers (keeps .venv; `make distclean` removes it too)

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
# Re-run `pip install -e .[dev]` only when pyproject.toml changes (or the venv is new).
STAMP  := $(VENV)/.nearfield-install-stamp
# Many tests are single-threaded Python between Dr.Jit kernels, so two workers on two cores
# finish the suite in less time than one. A test file stays on one worker (--dist loadfile),
# so a module's expensive fixture is built once. More than 4 workers would mostly add
# memory (up to ~2 GB each) for little gain.
TEST_JOBS ?= $(shell $(PYTHON) -c 'import os; print(max(1, min(4, len(os.sched_getaffinity(0)))))')

.DEFAULT_GOAL := test
.PHONY: setup system-deps demo test test-all bench clean distclean

setup: system-deps $(STAMP)

system-deps:
	@PYTHON='$(PYTHON)' VENV='$(VENV)' sh scripts/install-system-deps.sh

$(VPY): | system-deps
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(VPY)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[dev]'
	@touch $@

test: setup
	$(VPY) -m pytest -n $(TEST_JOBS) --dist loadfile

test-all: setup
	$(VPY) -m pytest -n $(TEST_JOBS) --dist loadfile -m ''

bench: setup
	@set -e; found=0; \
	for f in bench/bench_*.py; do \
	    [ -f "$$f" ] || continue; found=1; \
	    echo "== $$f"; $(VPY) "$$f"; \
	done; \
	[ "$$found" = 1 ] || echo "no benchmarks in bench/ yet (bench/bench_*.py)"

demo: setup
	$(VPY) -m nearfield.app.demo

clean:
	rm -rf build dist *.egg-info .pytest_cache .hypothesis
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
