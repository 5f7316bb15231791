# pkmpipe: every target runs inside .venv, which `make install` creates from pyproject.toml.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
RUN_DIR ?= data

.PHONY: install test test-all lint bench reproduce reproduce-five-bar reproduce-stewart smoke clean

# The reduced pipeline CI runs: a few short trajectories, a few epochs.
SMOKE_DIR ?= $(RUN_DIR)/smoke
SMOKE_SET ?= --set problem.N=15 --set dataset.n_trajectories=10 --set train.epochs=5 \
             --set 'evaluate.table2_N=[15]'

$(BIN)/pkm: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev,dask,bench]"
	touch $(BIN)/pkm

install: $(BIN)/pkm

lint: install
	$(BIN)/ruff check pkmpipe cli tests bench
	$(BIN)/ruff format --check pkmpipe cli tests bench
	$(BIN)/mypy

test: install lint
	$(BIN)/pytest -m "not slow" -q

test-all: install lint
	$(BIN)/pytest -q

bench: install
	$(BIN)/python -m bench.run

# Full reproduction of the paper's pipeline with the default (paper) configuration.
reproduce: install
	$(BIN)/pkm generate --run-dir $(RUN_DIR)
	$(BIN)/pkm cluster --run-dir $(RUN_DIR)
	$(BIN)/pkm train --run-dir $(RUN_DIR)
	$(BIN)/pkm evaluate --run-dir $(RUN_DIR)
	@echo "report: $(RUN_DIR)/report/report.md"

# The whole pipeline on the planar five-bar of SPEC §12 (configs/five_bar.toml), into its own folder.
FIVE_BAR_DIR ?= $(RUN_DIR)/five_bar
FIVE_BAR_SET ?= --config configs/five_bar.toml

reproduce-five-bar: install
	$(BIN)/pkm generate --run-dir $(FIVE_BAR_DIR) $(FIVE_BAR_SET)
	$(BIN)/pkm cluster --run-dir $(FIVE_BAR_DIR) $(FIVE_BAR_SET)
	$(BIN)/pkm train --run-dir $(FIVE_BAR_DIR) $(FIVE_BAR_SET)
	$(BIN)/pkm evaluate --run-dir $(FIVE_BAR_DIR) $(FIVE_BAR_SET)
	@echo "report: $(FIVE_BAR_DIR)/report/report.md"

# The whole pipeline on the 6-DOF Gough–Stewart platform of SPEC §12 (configs/stewart.toml), into
# its own folder: 12 state inputs plus the goal's 6; outputs the 6 leg forces and h.
STEWART_DIR ?= $(RUN_DIR)/stewart
STEWART_SET ?= --config configs/stewart.toml

reproduce-stewart: install
	$(BIN)/pkm generate --run-dir $(STEWART_DIR) $(STEWART_SET)
	$(BIN)/pkm cluster --run-dir $(STEWART_DIR) $(STEWART_SET)
	$(BIN)/pkm train --run-dir $(STEWART_DIR) $(STEWART_SET)
	$(BIN)/pkm evaluate --run-dir $(STEWART_DIR) $(STEWART_SET)
	@echo "report: $(STEWART_DIR)/report/report.md"

smoke: install
	$(BIN)/pkm generate --run-dir $(SMOKE_DIR) $(SMOKE_SET)
	$(BIN)/pkm cluster --run-dir $(SMOKE_DIR) $(SMOKE_SET)
	$(BIN)/pkm train --run-dir $(SMOKE_DIR) $(SMOKE_SET)
	$(BIN)/pkm evaluate --run-dir $(SMOKE_DIR) $(SMOKE_SET)
	@echo "smoke report: $(SMOKE_DIR)/report/report.md"

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
