"""Cached kernels load without refreshing numba's compiler, and give the same numbers.

Each check runs in a fresh process, the only place where "loaded from the disk
cache, nothing compiled yet" holds.  One lean process runs every preset and then
compiles a kernel of its own; a lean process that had to compile what the cache
lacked (a cold cache: it refreshed, and wrote the cache) is run once more, and that
second one is the one checked.  One process loads the way numba does.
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
fresh = None
if sys.argv[1] == "lean":  # then a kernel that is not cached: numba refreshes itself
    import math
    import numpy as np

    @jit.njit
    def kernel(x):
        y = np.sort(x)  # lowering implementations that only the refresh registers
        return y, math.sin(y[0]) + np.sqrt((x * x).sum())

    x = np.array([3.0, 1.0, 2.0])
    y, s = kernel(x)
    fresh = {"y": y.tolist(), "s": s, "want": math.sin(1.0) + float(np.sqrt(14.0)),
             "refreshed": len(cpu_target.target_context._registries) > 0}
print(json.dumps({"lean": jit.LEAN_LOADING, "refreshed": refreshed,
                  "metrics": metrics, "fresh": fresh}))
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


@pytest.fixture(scope="module")
def lean() -> dict:
    """A lean process whose every kernel came from the cache (if the first one compiled
    what the cache lacked, it refreshed: the second one, on the cache it wrote)."""
    out = _run("lean")
    return _run("lean") if out["refreshed"] else out


def test_a_lean_load_gives_numbas_numbers_without_its_refresh_and_numba_still_compiles(lean):
    """Both presets in each process (the two-link and the MuJoCo arm's kernels): no
    refresh after all of them ran, in the lean process, is none for each; then the lean
    process compiles a kernel of its own."""
    full = _run("numba")
    assert lean["lean"] is True
    assert lean["refreshed"] is False  # every kernel came from the cache, no refresh
    assert full["refreshed"] is True  # numba's own path does refresh: the check can fail
    # floats through json.dumps are repr: equal strings are equal bits
    assert lean["metrics"].keys() == {p for p, _ in PRESETS}
    assert json.dumps(lean["metrics"]) == json.dumps(full["metrics"])
    for preset in lean["metrics"].values():
        assert any(v["ise_q"] is not None for m in preset.values() for v in m.values())
    # and after the cached kernels loaded lean (no refresh), numba compiles a new kernel,
    # refreshing its compiler itself, and it gives the right numbers
    fresh = lean["fresh"]
    assert fresh["y"] == [1.0, 2.0, 3.0], fresh
    assert fresh["s"] == fresh["want"], fresh
    assert fresh["refreshed"] is True
