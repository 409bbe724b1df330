# The two commands of the README: `make demo` flies the paper's experiment on the built-in
# simulator, `make test` runs the lint/type gate and the whole test suite. Both make their own venv.
# Also: `make test-fast` (the gate without the end-to-end flights), `make repeat N=20 ARGS=...`
# (a test selection N times in a row, stopping at the first failing run), `make bench`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-multihost test-fast repeat lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/duss demo $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

# `make test` flies the PX4 tests against DUSS_PX4_BIN, or, when that is unset, against the shared
# PX4 v1.16 SITL build beside the checkout (../shared/px4-v1.16.0-sitl) when it exists; with neither
# they skip. With a binary named, a PX4 test that skips fails. `DUSS_PX4_BIN= make test` (set but
# empty) leaves PX4 out. The `multihost` flights (Zenoh demo, GCS on its own namespace host) are
# not yet in the gate: `make test-multihost` runs them.
PX4_SHARED := ../shared/px4-v1.16.0-sitl/bin/px4
PX4_ENV = DUSS_PX4_BIN="$${DUSS_PX4_BIN-$(abspath $(wildcard $(PX4_SHARED)))}"

test: lint
	$(PX4_ENV) $(BIN)/pytest -n 2 --dist loadgroup -q -rfEs -m "not multihost" $(ARGS)

test-multihost: $(STAMP)
	$(PX4_ENV) $(BIN)/pytest -n 2 --dist loadgroup -q -rfEs -m multihost $(ARGS)

# The same gate without the multi-minute flights of real processes (pytest marker `flight`).
test-fast: lint
	$(BIN)/pytest -n 2 --dist loadgroup -q -rfEs -m "not flight" $(ARGS)

# Run one test selection N times in a row, e.g. make repeat N=20 ARGS="-m 'not flight'";
# stops and exits non-zero at the first failing run.
N ?= 10
repeat: $(STAMP)
	@case "$(N)" in ''|*[!0-9]*|0) echo "repeat: N must be a positive integer, got '$(N)'"; exit 2;; esac; \
	start=$$(date +%s); \
	for i in $$(seq 1 $(N)); do \
	  echo "=== run $$i/$(N): pytest -n 2 --dist loadgroup $(ARGS)"; \
	  $(PX4_ENV) $(BIN)/pytest -n 2 --dist loadgroup -q -rfE $(ARGS) || { echo "=== run $$i/$(N) FAILED ($$(( $$(date +%s) - start )) s)"; exit 1; }; \
	done; \
	echo "=== $(N)/$(N) runs passed in $$(( $$(date +%s) - start )) s"

bench: $(STAMP)
	$(BIN)/python bench/run_all.py $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
