# pkmpipe: every target runs inside .venv, which `make install` creates from pyproject.toml.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
RUN_DIR ?= data

.PHONY: install test test-all lint bench reproduce smoke clean

$(BIN)/pkm: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev,dask,bench]"
	touch $(BIN)/pkm

install: $(BIN)/pkm

lint: install
	$(BIN)/ruff check pkmpipe cli tests bench
	$(BIN)/mypy

test: install lint
	$(BIN)/pytest -m "not slow" -q

test-all: install lint
	$(BIN)/pytest -q

bench: install
	$(BIN)/python -m bench.run

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
