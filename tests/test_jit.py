"""Cached kernels load without refreshing numba's compiler, and give the same numbers.

Each check runs in a fresh process, the only place where "loaded from the disk
cache, nothing compiled yet" holds.  The first process warms the cache.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.process

RUN = """
import json, sys
import numba.core.caching as caching
from numba.core.registry import cpu_target
from telerecon import jit
from telerecon.config import load_scenario
from telerecon.engine import run_scenario

if sys.argv[1] == "numba":  # numba's own loading, as without telerecon.jit
    caching.Cache.load_overload = jit.NUMBA_LOAD
metrics = {}
for preset, methods in zip(sys.argv[2::2], sys.argv[3::2]):  # one process, every preset
    cfg = {"sim.T": 3.0, "channel.delay": 0.5, "local.methods": methods.split(",")}
    results = run_scenario(load_scenario(preset, cfg), keep=False)
    metrics[preset] = {r.label: {m: r.metrics[m] for m in cfg["local.methods"]}
                       for r in results}
# numba's lowering registries are installed only when it refreshes its compiler
refreshed = len(cpu_target.target_context._registries) > 0
print(json.dumps({"lean": jit.LEAN_LOADING, "refreshed": refreshed,
                  "metrics": metrics}))
"""


#: each preset and its methods, run one after the other in each process
PRESETS = [("ideal", "proposed,no_torque,hgp,twin"),
           ("arm3_ideal", "proposed,no_torque,hgp,cascade")]


def _run(mode: str) -> dict:
    args = [a for pm in PRESETS for a in pm]
    out = subprocess.run([sys.executable, "-c", RUN, mode, *args],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.splitlines()[-1])


def test_a_lean_load_gives_numbas_numbers_without_its_refresh():
    """Both presets in each process (the two-link and the MuJoCo arm's kernels): no
    refresh after all of them ran, in the lean process, is none for each."""
    _run("lean")  # compiles what the cache lacks (and refreshes then)
    lean, full = _run("lean"), _run("numba")
    assert lean["lean"] is True
    assert lean["refreshed"] is False  # every kernel came from the cache, no refresh
    assert full["refreshed"] is True  # numba's own path does refresh: the check can fail
    # floats through json.dumps are repr: equal strings are equal bits
    assert lean["metrics"].keys() == {p for p, _ in PRESETS}
    assert json.dumps(lean["metrics"]) == json.dumps(full["metrics"])
    for preset in lean["metrics"].values():
        assert any(v["ise_q"] is not None for m in preset.values() for v in m.values())


COMPILE_AFTER = """
import math
import numpy as np
from numba.core.registry import cpu_target
from telerecon.jit import njit
from telerecon.metrics import method_metrics

# a cached kernel, loaded lean
q = np.linspace(0.0, 1.0, 200).reshape(100, 2)
method_metrics(np.arange(100) * 1e-3, q, q, q + 0.01, q, 1e-3, 0.01, 3.0)
assert not cpu_target.target_context._registries

@njit  # not cached: numba compiles, after refreshing its compiler itself
def fresh(x):
    y = np.sort(x)  # lowering implementations that only the refresh registers
    return y, math.sin(y[0]) + np.sqrt((x * x).sum())

x = np.array([3.0, 1.0, 2.0])
y, s = fresh(x)
assert list(y) == [1.0, 2.0, 3.0], y
assert s == math.sin(1.0) + float(np.sqrt(14.0)), s
assert cpu_target.target_context._registries
print("ok")
"""


def test_numba_compiles_after_a_lean_load():
    subprocess.run([sys.executable, "-c", COMPILE_AFTER.replace("assert not", "#")],
                   capture_output=True, timeout=600)  # warms the cache
    out = subprocess.run([sys.executable, "-c", COMPILE_AFTER], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]
