"""Each command pays only for what it uses: ``python -X importtime`` on real processes.

``-X importtime`` writes one stderr line per module imported, so these tests
see every import, including those done while the command runs (numba loading
its cache, a sink opening), not only the ones at start-up.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.process

#: the heavy packages a command must not import unless it uses them
NOTHING_HEAVY = {"mujoco", "numba", "llvmlite", "rerun", "pyarrow", "scipy", "matplotlib",
                 "dask", "distributed", "pandas", "polars", "duckdb"}
#: what a headless run must leave out: it logs nothing and writes no table
HEADLESS_FORBIDDEN = {"rerun", "rerun_bindings", "pyarrow", "matplotlib", "dask",
                      "distributed", "pandas", "polars", "duckdb"}


def imported(*args: str) -> tuple[set[str], subprocess.CompletedProcess]:
    """Top-level packages ``python -X importtime -m telerecon ARGS`` imports, and the process."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "telerecon", *args],
                         capture_output=True, text=True, timeout=300)
    names = set()
    for line in out.stderr.splitlines():
        # "import time:  self [us] | cumulative | <indent>package.module"
        if line.startswith("import time:") and line.count("|") == 2:
            name = line.rsplit("|", 1)[1].strip()
            if name != "imported package":
                names.add(name.split(".")[0])
    return names, out


@pytest.mark.parametrize("args", [["list"], ["keys"], ["keys", "--names"], ["--help"],
                                  ["--version"], ["run", "--help"]])
def test_listing_commands_import_nothing_heavy(args):
    names, out = imported(*args)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "telerecon" in names and "argparse" in names  # the parse saw the imports
    assert not names & NOTHING_HEAVY, sorted(names & NOTHING_HEAVY)


def test_a_headless_run_imports_no_viewer_no_table_no_plot():
    names, out = imported("run", "ideal", "--headless", "--set", "sim.T=0.1",
                          "--set", "channel.delay=0.05")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "proposed" in out.stdout
    # it did simulate: MuJoCo and numba are there, so the parse is not vacuous
    assert {"mujoco", "numba"} <= names
    assert not names & HEADLESS_FORBIDDEN, sorted(names & HEADLESS_FORBIDDEN)


def test_a_saved_run_does_import_rerun(tmp_path):
    """The same parse on a run that logs: Rerun is there (the check above could fail)."""
    names, out = imported("run", "ideal", "--save", str(tmp_path / "r.rrd"), "--set",
                          "sim.T=0.1", "--set", "channel.delay=0.05")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "rerun" in names and (tmp_path / "r.rrd").is_file()


LOADED = """
import sys
from telerecon.config import load_scenario
from telerecon.engine import run_scenario
from telerecon.local import observers
from telerecon.robot import dynamics
run_scenario(load_scenario(sys.argv[1], {"sim.T": 0.2, "channel.delay": 0.1,
                                         "local.methods": sys.argv[2].split(",")}))
kernels = {"observe_twolink": observers._observe_jit,
           "observe_mujoco": observers._observe_mujoco_jit,
           "mujoco_batch": dynamics._accel_batch, "mujoco_mass": dynamics._mj_mass_batch,
           "twolink_batch": dynamics._twolink_accel_batch}
print(sorted(k for k, fn in kernels.items() if fn.signatures))
"""


@pytest.mark.parametrize(("preset", "methods", "loaded"), [
    # the analytic arm: its observer loop, never the MuJoCo one
    ("ideal", "proposed,hgp", ["observe_twolink", "twolink_batch"]),
    # baselines only: no observer loop at all (the SMDO still runs on the model)
    ("ideal", "hold,extrapolate", ["twolink_batch"]),
    # an arm on MuJoCo-computed dynamics: the MuJoCo loop only
    ("arm3_ideal", "proposed", ["mujoco_batch", "mujoco_mass", "observe_mujoco"]),
])
def test_compiled_kernels_load_only_when_they_run(preset, methods, loaded):
    out = subprocess.run([sys.executable, "-c", LOADED, preset, methods], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == str(loaded)
