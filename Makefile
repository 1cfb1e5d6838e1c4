# The quick start: `make run` runs the paper's experiment, `make test` the test suite.
# Both install the project into .venv/ first when needed (only Python >= 3.11 and make).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "dilic needs Python >= 3.11; set PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,arms,live,cluster]'
	@touch $(STAMP)

run: install
	$(BIN)/dilic simulate $(ARGS)

test: install
	DILIC_NO_SKIP=$${DILIC_NO_SKIP:-1} $(BIN)/python -m pytest $(PYTEST_ARGS)

bench: install
	$(BIN)/python benchmarks/step.py

clean:
	rm -rf $(VENV) build *.egg-info
