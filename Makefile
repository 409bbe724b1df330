# The two commands of the README: `make demo` flies the paper's experiment on the built-in
# simulator, `make test` runs the lint/type gate and the whole test suite. Both make their own venv.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/duss demo $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# Real PX4 SITL for the PX4 tests: DUSS_PX4_BIN if set (empty: none), else the shared build
# beside the checkout when it exists. With a binary named, a PX4 test that skips fails.
PX4_SHARED := ../shared/px4-v1.16.0-sitl/bin/px4

test: lint
	DUSS_PX4_BIN="$${DUSS_PX4_BIN-$(abspath $(wildcard $(PX4_SHARED)))}" \
		$(BIN)/pytest -n 2 --dist loadgroup -q -rfEs $(ARGS)

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
