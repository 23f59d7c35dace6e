# telerecon: `make demo` sets up .venv and runs the paper's main scenario;
# `make test` sets up .venv and runs the test suite (`make test-fast`: its in-process part).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test test-fast bench report robustness same-numbers bytecode bytecode-core clean

# the package and its dependencies only: all `make demo` needs
$(BIN)/.installed-core: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $@

# and the test extra: everything the tests, the report and the benchmarks need
# (CI's `make test` starts from a bare machine)
$(BIN)/.installed: $(BIN)/.installed-core
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

# The package's bytecode, compiled here (only what is stale): a machine may set
# PYTHONDONTWRITEBYTECODE (this one does), and every process would then compile
# the package's modules again, 60 ms of each command's start-up.  Its folders are
# pyproject.toml's package-dir.
COMPILE = $(BIN)/python -c "import compileall, tomllib; \
	dirs = tomllib.load(open('pyproject.toml', 'rb'))['tool']['setuptools']['package-dir']; \
	ok = [compileall.compile_dir(d, quiet=1) for d in sorted(set(dirs.values()))]; \
	raise SystemExit(0 if all(ok) else 1)"

# numba's disk cache, warmed once for every cached kernel (scripts/warm_kernels.py): in a
# fresh clone each test worker, and each process a test starts before a worker has
# written the cache, would otherwise compile the same kernels again (about 30 s of CPU
# each).  numba keys an entry on its source file and recompiles a stale one by itself;
# the stamp only spares the warm-up when no source file changed.
KERNEL_SRC := $(wildcard telerecon/*.py robot/*.py remote/*.py channel/*.py local/*.py)

$(VENV)/.kernels: $(BIN)/.installed $(KERNEL_SRC) scripts/warm_kernels.py
	$(BIN)/python scripts/warm_kernels.py
	touch $@

bytecode: $(BIN)/.installed $(VENV)/.kernels
	@$(COMPILE)

bytecode-core: $(BIN)/.installed-core
	@$(COMPILE)

demo: bytecode-core
	$(BIN)/telerecon run ideal --save recordings/ideal.rrd
	$(BIN)/telerecon run ideal --set sim.gravity=0 --save recordings/ideal_g0.rrd

# everything: the tests that may share the machine on two pytest-xdist workers (a file's
# tests stay on one worker, sharing its module fixtures), then the realtime ones alone
# (they wait on the wall clock: nothing else may run beside them)
test: bytecode
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not realtime" -n 2 --dist loadfile
	$(BIN)/python -m pytest -q -m realtime

# the base of the pyramid: no process started, no wall clock waited on, no live nodes run
# in threads (two workers too)
test-fast: bytecode
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not process and not realtime and not slow" -n 2 --dist loadfile

report: bytecode
	$(BIN)/telerecon report --out docs

# every method on 4 links x 5 model errors x 2 arms x 3 seeds: docs/robustness.{md,png,csv}
robustness: bytecode
	$(BIN)/python scripts/robustness.py --out docs

bench: bytecode
	$(BIN)/python benchmarks/bench.py
	$(BIN)/python benchmarks/logging_overhead.py
	$(BIN)/python benchmarks/sweep_scaling.py
	$(BIN)/python benchmarks/startup.py
	$(BIN)/python benchmarks/live.py

# every preset's metrics and the delay_sweep rows, against those recorded before the
# package move (this machine's numbers: a refactor must reproduce them bit for bit)
same-numbers: bytecode
	$(BIN)/python benchmarks/same_numbers.py --check benchmarks/same_numbers_ref.json

clean:
	rm -rf $(VENV) recordings .pytest_cache
