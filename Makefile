# Two commands do all set-up on a fresh machine:  `make demo`  and  `make test`.
# Both install the exact versions in requirements.lock (torch==2.13.0 included: the CPU build on
# our machines). GPU users: README, "Dependencies".
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
LOCK := requirements.lock
LATEST ?= .venv-latest
PYTEST_ARGS ?= -q --timeout=900 tests

.PHONY: venv demo test test-fast lint format test-latest lock bench clean

# Editing the lock or pyproject rebuilds the venv from scratch: nothing left over from an older set.
$(BIN)/.installed: pyproject.toml $(LOCK)
	rm -rf $(VENV)
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q "$$(grep -E '^pip==' $(LOCK))"
	$(BIN)/python -m pip install -q -r $(LOCK)
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	# the encoder's numba kernels, compiled once per install into numba's cache (never per worker process)
	$(BIN)/python -m spodify.encoder.warm
	touch $@

venv: $(BIN)/.installed

demo: venv
	bash scripts/demo.sh $(BIN)/python

test: venv
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest $(PYTEST_ARGS)

# ruff (pyproject's [tool.ruff]): the lint rules and the formatter's layout; CI runs it before the tests.
lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: venv
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# While developing: everything but the tests marked slow (CI and `make test` run those too).
test-fast: venv
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -m "not slow" $(PYTEST_ARGS)

# Drift check (does not gate CI): the newest releases pyproject's ranges allow, in $(LATEST),
# then the suite. torch stays at the locked release (a newer one is a multi-GB CUDA download here).
# When it passes, `make lock` writes those versions into the lock.
test-latest:
	rm -rf $(LATEST)
	$(PY) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install -q --upgrade pip
	$(LATEST)/bin/python -m pip install -q "$$(grep -E '^torch==' $(LOCK))"
	$(LATEST)/bin/python -m pip install -q -e '.[dev]'
	$(LATEST)/bin/python -m pip check
	$(LATEST)/bin/python scripts/lock.py diff $(LOCK)
	OMP_NUM_THREADS=1 $(LATEST)/bin/python -m pytest $(PYTEST_ARGS)

lock:
	test -x $(LATEST)/bin/python || { echo "run 'make test-latest' first (and let it pass)"; exit 2; }
	$(LATEST)/bin/python scripts/lock.py write $(LOCK)
	@echo "now run 'make test' (reinstalls from the new lock) and commit $(LOCK)"

bench: venv
	$(BIN)/python benchmarks/encode.py

clean:
	rm -rf $(VENV) $(LATEST) outputs multirun .cache
