"""A plug-in that raises or returns the wrong shape fails its own rows, and only those.

The plug-ins below are registered on import, so a worker pool (a real process
with ``local.plugins=test_plugin_faults``) has them too.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import telerecon as tr
from telerecon import sweeps as sw
from telerecon.engine import ObserverFault, _checked_step
from telerecon.local import ObserverChunk

SETS = ["--set", "sim.T=3", "--set", "channel.delay=0.5"]


class Raises:
    """Fine for its first chunk, then raises: the fault lands mid-run."""

    def __init__(self, cfg, model):
        self.calls = 0

    def step(self, rx):
        self.calls += 1
        if self.calls > 1:
            raise RuntimeError("sensor model exploded")
        return ObserverChunk(x1=rx["q"].copy(), x2=rx["qd"].copy())


class OneColumn:
    """(N, 1) estimates of a 2-joint arm: numpy would broadcast them into an ISE."""

    def __init__(self, cfg, model):
        pass

    def step(self, rx):
        n = len(rx["valid"])
        return ObserverChunk(x1=np.zeros((n, 1)), x2=np.zeros((n, 1)))


class RefusesToBuild:
    """Its factory raises, as a plug-in that checks the robot it is given might."""

    def __init__(self, cfg, model):
        raise NotImplementedError(f"only for 7 joints, not {model.n}")


tr.register_observer("pf_raises", Raises)
tr.register_observer("pf_one_column", OneColumn)
tr.register_observer("pf_refuses", RefusesToBuild)


def _metrics(cli, methods, *extra):
    p = cli("run", "compare", "--json", "--headless", "--set", f"local.methods={methods}",
            *SETS, *extra)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)["metrics"]


@pytest.mark.parametrize("chunk", [[], ["--chunk", "1000"]])
def test_a_failing_plugin_leaves_the_built_in_methods_as_they_were(cli, chunk):
    alone = _metrics(cli, "proposed,hgp")
    mixed = _metrics(cli, "proposed,pf_raises,hgp,pf_one_column", *chunk)
    for m in ("proposed", "hgp"):
        assert mixed[m] == alone[m]  # bit for bit
        assert "failed" not in mixed[m]
    if chunk:  # raises in its second chunk
        assert mixed["pf_raises"]["failed"] == ("plug-in 'pf_raises' raised RuntimeError: "
                                                "sensor model exploded")
    else:  # one chunk: its output is the received sample, a real (bad) estimate
        assert "failed" not in mixed["pf_raises"] and mixed["pf_raises"]["ise_q"] > 0
    shape = "1000" if chunk else "3000"
    assert mixed["pf_one_column"]["failed"] == (
        f"plug-in 'pf_one_column' returned x1 of shape ({shape}, 1) and x2 of shape "
        f"({shape}, 1); expected ({shape}, 2) (samples, joints) each")
    assert mixed["pf_one_column"]["ise_q"] is None


def test_a_plugin_that_cannot_be_built_fails_alone(cli):
    alone = _metrics(cli, "proposed,hgp")
    mixed = _metrics(cli, "pf_refuses,proposed,hgp")
    assert list(mixed)[:3] == ["pf_refuses", "proposed", "hgp"]
    assert mixed["proposed"] == alone["proposed"] and mixed["hgp"] == alone["hgp"]
    assert mixed["pf_refuses"]["failed"] == ("plug-in 'pf_refuses' raised NotImplementedError "
                                             "when built: only for 7 joints, not 2")
    only = _metrics(cli, "pf_refuses")
    assert "when built" in only["pf_refuses"]["failed"]
    # the config itself is still checked: a bad built-in gain is the case's error
    p = cli("run", "compare", "--headless", "--set", "local.methods=pf_refuses,proposed",
            "--set", "local.Kp=[1, 2, 3]", *SETS)
    assert p.returncode == 2 and p.stderr.startswith("telerecon: error: ")


def test_the_table_says_which_method_failed(cli):
    p = cli("run", "compare", "--headless", "--chunk", "1000", "--set",
            "local.methods=proposed,pf_raises", *SETS)
    assert p.returncode == 0, p.stderr
    lines = {ln.split()[0]: ln for ln in p.stdout.splitlines() if ln.startswith("  pf_")
             or ln.startswith("  proposed")}
    assert lines["pf_raises"].endswith("failed: plug-in 'pf_raises' raised RuntimeError: "
                                       "sensor model exploded")
    assert lines["proposed"].endswith("ok")


def test_the_api_keeps_the_other_trajectories(cli):
    res = tr.run("compare", {"sim.T": 3.0, "channel.delay": 0.5,
                             "local.methods": ["proposed", "pf_one_column"]})[0]
    assert set(res.failed) == {"pf_one_column"}
    assert np.isnan(res.local.x1["pf_one_column"]).all()
    assert np.isfinite(res.local.x1["proposed"]).all()


def test_checked_step_accepts_array_likes_and_names_what_is_wrong():
    rx = {"valid": np.ones(4, bool), "q": np.zeros((4, 2))}

    class Lists:
        def step(self, rx):
            return ObserverChunk(x1=[[0.0, 1.0]] * 4, x2=[[0.0, 0.0]] * 4)

    class Words:
        def step(self, rx):
            return ObserverChunk(x1=[["a", "b"]] * 4, x2=[["a", "b"]] * 4)

    class NoChunk:
        def step(self, rx):
            return np.zeros((4, 2))

    out = _checked_step("lists", Lists(), rx, 4, 2)
    assert out.x1.shape == (4, 2) and out.x1.dtype == float
    with pytest.raises(ObserverFault, match="method 'words' returned ObserverChunk, not an "
                                            "ObserverChunk of float arrays"):
        _checked_step("words", Words(), rx, 4, 2)
    with pytest.raises(ObserverFault, match="method 'bare' returned ndarray"):
        _checked_step("bare", NoChunk(), rx, 4, 2)
    arr = ObserverChunk(x1=np.zeros((4, 2)), x2=np.ones((4, 2)))

    class Same:
        def step(self, rx):
            return arr

    assert _checked_step("same", Same(), rx, 4, 2) is arr  # built-ins pass through, no copy


@pytest.mark.parametrize("workers", ["1", pytest.param("2", marks=pytest.mark.process)])
def test_in_a_sweep_only_the_plugins_rows_fail(cli, tmp_path, workers):
    out = tmp_path / "res.parquet"
    args = ["sweep", "compare", "--grid", "channel.delay=0.5,1", "--set", "sim.T=3", "--set",
            "local.methods=proposed,pf_one_column", "--set",
            "local.plugins=test_plugin_faults", "--out", str(out), "--workers", workers]
    if workers == "1":
        p = cli(*args)
    else:  # a real pool: the workers import the plug-in module by name
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
        p = subprocess.run([sys.executable, "-m", "telerecon", *args], capture_output=True,
                           text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr
    rows = {(r["channel.delay"], r["method"]): r for r in sw.read_results(out).to_pylist()}
    assert len(rows) == 4
    for d in (0.5, 1.0):
        ok = rows[d, "proposed"]
        assert ok["status"] == "ok" and ok["error"] is None and ok["ise_q"] > 0
        single = _metrics(cli, "proposed", "--set", f"channel.delay={d}")
        assert ok["ise_q"] == single["proposed"]["ise_q"]
        bad = rows[d, "pf_one_column"]
        assert bad["status"] == "failed" and bad["ise_q"] is None
        assert "plug-in 'pf_one_column' returned x1 of shape (3000, 1)" in bad["error"]
