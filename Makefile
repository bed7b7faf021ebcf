# Two commands for a newcomer: `make demo` and `make test` (both set up .venv first).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gfnav experiment paper-section6 --out out/paper_section6
	$(BIN)/gfnav experiment ekf-vs-openloop --fast --out out/ekf_vs_openloop
	$(BIN)/gfnav experiment calibration-montecarlo --fast --out out/calibration_montecarlo
	$(BIN)/gfnav experiment faults --fast --out out/faults
	@echo "demo results and figures are in out/ (see README)"

# The suite runs on every core (pytest-xdist): 100–200 s on 2 cores, by the machine's load (docs/design.md).
test: $(STAMP)
	$(BIN)/ruff check gfnav calibration experiments tests
	$(BIN)/python -m pytest -n auto

bench: $(STAMP)
	$(BIN)/python -m gfnav.experiments.bench_openloop
	$(BIN)/python -m gfnav.experiments.bench_ekf
	$(BIN)/python -m gfnav.experiments.bench_campaign

clean:
	rm -rf $(VENV) out .pytest_cache
