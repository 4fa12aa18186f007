# omnibench: the README's two commands.
#   make bench   set up (venv, packages, libllvm19), run the quick suite, write reports/quick/report.md
#   make test    set up, then run the test suite
VENV ?= .venv
OMNIBENCH := $(VENV)/bin/omnibench
# two test processes on a 2-core machine (pytest-xdist), a test file per process
PYTEST_ARGS ?= -q -n auto --dist loadfile

.PHONY: setup bench test baseline check lock real real-datasets clean

setup:
	@bash scripts/bootstrap.sh

bench: setup
	$(OMNIBENCH) run bench/suites/quick.toml --out reports/quick

# A fresh machine is the reference: the tests and the check use an empty cache of their own
# (never ~/.cache/omnibench), removed afterwards.
test: setup
	@set -e; cache=$$(mktemp -d "$${TMPDIR:-/tmp}/omnibench-test-cache.XXXXXX"); trap 'rm -rf "$$cache"' EXIT; \
	export OMNIBENCH_CACHE="$$cache" OMNIBENCH_TEST_CACHE="$$cache"; \
	echo "make test: empty cache $$cache"; \
	$(VENV)/bin/python -m pytest $(PYTEST_ARGS); \
	$(OMNIBENCH) check bench/suites/quick.toml --baseline results/baselines/quick.parquet --run-dir reports/check-quick --quiet

# the real image sets of ../shared/real (datasets/ is committed; this regenerates it)
real-datasets: setup
	$(VENV)/bin/python -m omnibench.interop.real --out datasets

real: setup
	$(OMNIBENCH) run bench/suites/real.toml --out reports/real

# re-record a suite's regression baseline from an empty cache (commit the file, and say why in the
# commit): `make baseline` (quick, about 2 min), `make baseline SUITE=paper` (37 min on 2 cores)
SUITE ?= quick
baseline: setup
	@set -e; cache=$$(mktemp -d "$${TMPDIR:-/tmp}/omnibench-baseline-cache.XXXXXX"); trap 'rm -rf "$$cache"' EXIT; \
	$(OMNIBENCH) baseline bench/suites/$(SUITE).toml --out results/baselines/$(SUITE).parquet \
	  --run-dir reports/baseline-$(SUITE) --cache "$$cache" --quiet

# check a suite against its baseline from an empty cache; a refactoring proves that no number moved
# with `make check SUITE=paper CHECK_ARGS=--strict`
CHECK_ARGS ?=
check: setup
	@set -e; cache=$$(mktemp -d "$${TMPDIR:-/tmp}/omnibench-check-cache.XXXXXX"); trap 'rm -rf "$$cache"' EXIT; \
	$(OMNIBENCH) check bench/suites/$(SUITE).toml --baseline results/baselines/$(SUITE).parquet \
	  --run-dir reports/check-$(SUITE) --cache "$$cache" --quiet $(CHECK_ARGS)

# refresh constraints.txt: a fresh venv with the newest versions pyproject.toml allows, frozen
lock:
	@set -e; tmp=$$(mktemp -d); trap 'rm -rf "$$tmp"' EXIT; \
	VENV="$$tmp/venv" OMNIBENCH_UNPINNED=1 bash scripts/bootstrap.sh; \
	{ sed -n '/^#/p' constraints.txt; "$$tmp/venv/bin/python" -m pip freeze --exclude-editable \
	  | grep -v -i '^omnibench'; } > constraints.txt.new; mv constraints.txt.new constraints.txt; \
	echo "constraints.txt refreshed: review the diff, run make test, re-record the baselines (make baseline)"

clean:
	rm -rf reports/quick .pytest_cache
