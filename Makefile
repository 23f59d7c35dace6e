# telerecon: `make demo` sets up .venv and runs the paper's main scenario;
# `make test` sets up .venv and runs the test suite.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test bench report same-numbers clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/telerecon run ideal --save recordings/ideal.rrd
	$(BIN)/telerecon run ideal --set sim.gravity=0 --save recordings/ideal_g0.rrd

test: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

report: $(BIN)/.installed
	$(BIN)/telerecon report --out docs

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/bench.py
	$(BIN)/python benchmarks/logging_overhead.py
	$(BIN)/python benchmarks/sweep_scaling.py
	$(BIN)/python benchmarks/startup.py
	$(BIN)/python benchmarks/live.py

# every preset's metrics and the delay_sweep rows, against those recorded before the
# package move (this machine's numbers: a refactor must reproduce them bit for bit)
same-numbers: $(BIN)/.installed
	$(BIN)/python benchmarks/same_numbers.py --check benchmarks/same_numbers_ref.json

clean:
	rm -rf $(VENV) recordings .pytest_cache
