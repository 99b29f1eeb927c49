# Two commands: `make demo` (the main job) and `make test` (the test suite).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,bench]"
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/stemu demo

# protocol/'s 100 % line coverage is measured on its own tests (tests/protocol); the rest of the suite
# runs without the coverage tracer, which costs Python-heavy tests ~1/3 more CPU time (BENCHMARKS.md,
# "Test suite"). Both runs always run; either failing fails the target.
test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider --cov=protocol --cov-report=term-missing:skip-covered \
		--cov-fail-under=100 tests/protocol; a=$$?; \
	$(PY) -m pytest -q -p no:cacheprovider --ignore=tests/protocol; b=$$?; \
	test $$a -eq 0 && test $$b -eq 0

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) bench/sensor.py && $(PY) bench/protocol.py && $(PY) bench/dynamics.py

clean:
	rm -rf $(VENV) build *.egg-info
