"""Each command pays only for what it uses: ``python -X importtime`` on real processes.

``-X importtime`` writes one stderr line per module imported, so these tests
see every import, including those done while the command runs (numba loading
its cache, a sink opening), not only the ones at start-up.

One interpreter (HARNESS, started once: one process test) runs every case, each in
a child forked from it while it has imported nothing of telerecon's or of the
heavy packages: each case starts from the state ``python -X importtime -m
telerecon ARGS`` starts from (the interpreter, ``runpy``), and its stderr is a
file of its own, so its importtime lines are exactly the imports that case did.
The kernel cases fork later, from the state LOADED's script was in before it
ran anything (its imports done, no kernel compiled or loaded: checked there).
"""

from __future__ import annotations

import json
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

LISTING = [["list"], ["keys"], ["keys", "--names"], ["--help"], ["--version"],
           ["run", "--help"]]
#: what a script (or the package's own modules) does that only builds a configuration, and
#: a live node's side of its logging (Rerun is imported by its logging process alone)
LIGHT_MODULES = ["telerecon", "telerecon.cli", "telerecon.config", "telerecon.local.registry",
                 "telerecon.logproc"]

#: the kernel cases: (preset, methods, the kernels that load)
KERNELS = [
    # the analytic arm: its observer loop, never the MuJoCo one
    ("ideal", "proposed,hgp", ["observe_twolink", "twolink_batch"]),
    # baselines only: no observer loop at all (the SMDO still runs on the model)
    ("ideal", "hold,extrapolate", ["twolink_batch"]),
    # an arm on MuJoCo-computed dynamics: the MuJoCo loop only
    ("arm3_ideal", "proposed", ["mujoco_batch", "mujoco_mass", "observe_mujoco"]),
]

HARNESS = r"""
import json, os, runpy, sys

cases, folder = json.loads(sys.argv[1]), sys.argv[2]


def forked(name, body):
    # body() in a child forked from this process as it is now, its stdout and stderr
    # (file descriptors 1 and 2: what -X importtime writes to) files of its own; its
    # exit status as sys.exit gives it
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            for fd, ext in ((1, "out"), (2, "err")):
                f = os.open(os.path.join(folder, f"{name}.{ext}"),
                            os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
                os.dup2(f, fd)
                os.close(f)
            body()
            code = 0
        except SystemExit as e:
            if e.code is None or isinstance(e.code, int):
                code = e.code or 0
            else:
                print(e.code, file=sys.stderr)
        except BaseException:
            import traceback
            traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def command(args):
    def body():
        sys.argv = [None, *args]  # run_module puts the module's path first, as -m does
        runpy.run_module("telerecon", run_name="__main__", alter_sys=True)
    return body


def imports(modules):
    def body():
        for m in modules:
            __import__(m)
    return body


status = {}
for name, how, what in cases["fresh"]:
    status[name] = forked(name, command(what) if how == "command" else imports(what))

# the kernel cases: LOADED's imports, then one fork per run
from telerecon.config import load_scenario
from telerecon.engine import run_scenario
from telerecon.local import observers
from telerecon.robot import dynamics

kernels = {"observe_twolink": observers._observe_jit,
           "observe_mujoco": observers._observe_mujoco_jit,
           "mujoco_batch": dynamics._accel_batch, "mujoco_mass": dynamics._mj_mass_batch,
           "twolink_batch": dynamics._twolink_accel_batch}
status["nothing_loaded_before"] = sorted(k for k, fn in kernels.items() if fn.signatures)


def loaded(preset, methods):
    def body():
        run_scenario(load_scenario(preset, {"sim.T": 0.2, "channel.delay": 0.1,
                                            "local.methods": methods.split(",")}))
        print(sorted(k for k, fn in kernels.items() if fn.signatures))
    return body


for name, preset, methods in cases["kernels"]:
    status[name] = forked(name, loaded(preset, methods))
print(json.dumps(status))
"""


def _names(stderr: str) -> set[str]:
    """Top-level packages imported, from ``-X importtime``'s lines."""
    names = set()
    for line in stderr.splitlines():
        # "import time:  self [us] | cumulative | <indent>package.module"
        if line.startswith("import time:") and line.count("|") == 2:
            name = line.rsplit("|", 1)[1].strip()
            if name != "imported package":
                names.add(name.split(".")[0])
    return names


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """``{case: (packages imported, CompletedProcess)}`` of every case, from one HARNESS."""
    folder = tmp_path_factory.mktemp("imports")
    rrd = folder / "r.rrd"
    fresh = [(f"listing{i}", "command", args) for i, args in enumerate(LISTING)]
    fresh += [("light", "imports", LIGHT_MODULES),
              ("headless", "command", ["run", "ideal", "--headless", "--set", "sim.T=0.1",
                                       "--set", "channel.delay=0.05"]),
              ("saved", "command", ["run", "ideal", "--save", str(rrd), "--set", "sim.T=0.1",
                                    "--set", "channel.delay=0.05"])]
    kernels = [(f"kernels{i}", preset, methods) for i, (preset, methods, _) in enumerate(KERNELS)]
    cases = {"fresh": fresh, "kernels": kernels}
    harness = subprocess.run([sys.executable, "-X", "importtime", "-c", HARNESS,
                              json.dumps(cases), str(folder)], capture_output=True, text=True,
                             timeout=600)
    assert harness.returncode == 0, harness.stderr[-3000:]
    status = json.loads(harness.stdout.splitlines()[-1])
    out = {"nothing_loaded_before": status.pop("nothing_loaded_before"), "rrd": rrd}
    for name, code in status.items():
        stdout, stderr = ((folder / f"{name}.{ext}").read_text() for ext in ("out", "err"))
        out[name] = (_names(stderr), subprocess.CompletedProcess(name, code, stdout, stderr))
    return out


def _listing_commands_import_nothing_heavy(ran):
    for i, args in enumerate(LISTING):
        names, out = ran[f"listing{i}"]
        assert out.returncode == 0, (args, out.stderr[-2000:])
        assert "telerecon" in names and "argparse" in names, args  # the parse saw the imports
        assert not names & NOTHING_HEAVY, (args, sorted(names & NOTHING_HEAVY))


def _the_package_cli_and_config_import_nothing_heavy(ran):
    """What a script that only builds a configuration imports (it used to be its own
    process in tests/test_layout.py, with a sys.modules check)."""
    names, out = ran["light"]
    assert out.returncode == 0, out.stderr[-2000:]
    assert "telerecon" in names  # the parse saw the imports
    assert not names & NOTHING_HEAVY, sorted(names & NOTHING_HEAVY)


def _a_headless_run_imports_no_viewer_no_table_no_plot_and_a_saved_run_does(ran):
    names, out = ran["headless"]
    assert out.returncode == 0, out.stderr[-2000:]
    assert "proposed" in out.stdout
    # it did simulate: MuJoCo and numba are there, so the parse is not vacuous
    assert {"mujoco", "numba"} <= names
    assert not names & HEADLESS_FORBIDDEN, sorted(names & HEADLESS_FORBIDDEN)
    # the same parse on a run that logs: Rerun is there (the check above could fail)
    names, out = ran["saved"]
    assert out.returncode == 0, out.stderr[-2000:]
    assert "rerun" in names and ran["rrd"].is_file()
    # pyarrow converted the SDK's lists without importing pandas (installed here, by the
    # test extra): only pyarrow's question, refused, is on a line of its own (a real
    # import of pandas has lines for its submodules)
    assert "pyarrow" in names
    pandas = [ln for ln in out.stderr.splitlines() if ln.startswith("import time:")
              and ln.rsplit("|", 1)[1].strip().startswith("pandas.")]
    assert pandas == [], pandas[:5]


def _compiled_kernels_load_only_when_they_run(ran):
    assert ran["nothing_loaded_before"] == []  # each case starts with none loaded
    for i, (preset, methods, loaded) in enumerate(KERNELS):
        _, out = ran[f"kernels{i}"]
        assert out.returncode == 0, (preset, methods, out.stderr[-2000:])
        assert out.stdout.strip() == str(loaded), (preset, methods)


def test_each_command_imports_only_what_it_uses(ran):
    """Every case of the one HARNESS process, checked in turn."""
    _listing_commands_import_nothing_heavy(ran)
    _the_package_cli_and_config_import_nothing_heavy(ran)
    _a_headless_run_imports_no_viewer_no_table_no_plot_and_a_saved_run_does(ran)
    _compiled_kernels_load_only_when_they_run(ran)
