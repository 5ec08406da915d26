# omnirobot: every target creates the virtual environment it needs.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv test test-fast lint demo reproduce bench mutate doc-tables clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# the tests not marked slow (docs/testing.md §2), for a quick check while working; CI
# runs make test, every test
test-fast: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests

demo: $(STAMP)
	$(BIN)/omnirobot demo

# the paper's experiments (Tables I-IV, Figs. 4-7, conditions beyond the paper) with a
# report: results/paper/report.md and report.html
reproduce: $(STAMP)
	$(BIN)/omnirobot reproduce paper --out results/paper --overwrite

# engine benchmark (compiled vs Python path vs OpenSMC vs python-control); a few minutes
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python benchmarks/bench.py

# mutation testing (docs/testing.md): cosmic-ray over the modules of
# tests/mutation/modules.toml, each with its subset of tests; resumable (.mutate/);
# one module: make mutate MODULES=sliding; start over: make mutate FRESH=1
MODULES ?=
JOBS    ?= 2
mutate: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[mutate]'
	$(BIN)/python tests/mutation/run.py --jobs $(JOBS) $(if $(MODULES),--modules $(MODULES)) $(if $(FRESH),--fresh)

# the tables of measured figures in docs/ from their scripts (docs/tables.py); a test
# fails when one is stale
doc-tables: $(STAMP)
	$(BIN)/python docs/tables.py --write

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .pytest_cache .mutate
