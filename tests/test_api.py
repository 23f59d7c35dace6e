"""The Python API, the scenario scripts and plug-in observers."""

import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from telerecon import api, rrread
from telerecon.local import registry

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "scenarios").glob("paper_*.py")) + [ROOT / "scenarios" /
                                                              "plugin_smith.py"]
PLUGIN = "telerecon.scenarios.plugin_smith"


@pytest.fixture
def plugins(monkeypatch):
    """Plug-ins registered in this test are gone after it; the plug-in module imports anew."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.delitem(sys.modules, PLUGIN, raising=False)


def _script(script, *args, monkeypatch, capsys):
    """Run a scenario script as ``python SCRIPT ARGS`` would, in this process."""
    monkeypatch.setattr(sys, "argv", [str(script), *args])
    monkeypatch.setattr(sys, "excepthook", sys.excepthook)  # script_args sets its own
    runpy.run_path(str(script), run_name="__main__")
    return capsys.readouterr().out


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_every_scenario_script_runs_headless(script, tmp_path, monkeypatch, capsys, plugins):
    """In this process; that such a recording verifies is the process test's below."""
    assert len(script.read_text().splitlines()) < 60
    out = _script(script, "--headless", "--set", "sim.T=5", "--set", "sim.gravity=0",
                  monkeypatch=monkeypatch, capsys=capsys)
    assert out.strip()
    rrd = tmp_path / "s.rrd"
    out = _script(script, "--save", str(rrd), "--set", "sim.T=4", monkeypatch=monkeypatch,
                  capsys=capsys)
    assert out.strip()
    # the recording holds every case's arm over the whole run, and its blueprint
    qs = [e for e in rrread.entity_paths(rrd) if e.endswith("/remote/q/a")]
    assert qs and rrread.has_blueprint(rrd)
    for e in qs:
        t, _ = rrread.read_scalars(rrd, e)
        assert t[0] == 0.0 and t[-1] == pytest.approx(4.0, abs=0.02), e


@pytest.mark.process
def test_a_script_runs_as_a_process_and_reports_bad_input_in_one_line(tmp_path):
    """Real processes, started together: a script's exit status, its output, its recording
    as the Rerun SDK's own tool reads it (rerun rrd verify), and bad input as one line."""
    rrd = tmp_path / "s.rrd"
    good = [sys.executable, str(SCRIPTS[0]), "--save", str(rrd), "--set", "sim.T=3", "--set",
            "sim.gravity=0"]
    bad = [sys.executable, str(SCRIPTS[0]), "--headless", "--set", "channel.dealy=1"]
    procs = [subprocess.Popen(a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=ROOT) for a in (good, bad)]
    try:
        (out, err), (bad_out, bad_err) = (p.communicate(timeout=600) for p in procs)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert procs[0].returncode == 0, err
    assert out.strip()
    assert rrread.verify(rrd)[0] == 0
    assert procs[1].returncode == 2 and bad_out == ""
    assert bad_err.strip().splitlines() == [
        f"{SCRIPTS[0].name}: error: unknown config key 'channel.dealy'; "
        "did you mean 'channel.delay'?"]


def test_api_and_cli_give_identical_metrics(cli):
    sets = {"sim.T": 6.0, "disturbance.amplitude": 0.02, "sim.seed": 4}
    res = api.run("compare", sets)[0]
    args = sum((["--set", f"{k}={v}"] for k, v in sets.items()), [])
    p = cli("run", "compare", *args, "--json", "--headless")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["metrics"] == json.loads(json.dumps(res.metrics))


def test_api_runs_a_config_built_in_code_and_returns_arrays():
    cfg = api.scenario("ideal", {"sim.T": 5.0, "sim.gravity": 0.0}).config
    cases = {"d=0.5": api.scenario(cfg, {"channel.delay": 0.5}).config,
             "d=1": api.scenario(cfg, {"channel.delay": 1.0}).config}
    a, b = api.run(cases)
    assert (a.label, b.label) == ("d=0.5", "d=1")
    assert a.remote is b.remote  # one plant run
    assert a.local.x1["proposed"].shape == (5000, 2)
    e = a.remote.q - a.local.x1["proposed"]
    assert float(np.sum(e * e) * 0.001) == pytest.approx(a.metrics["proposed"]["ise_q"])


SETS = ["--set", f"local.plugins={PLUGIN}", "--set", "local.methods=proposed,smith", "--set",
        "sim.T=4"]


def test_plugin_runs_beside_the_built_ins_in_run_and_rerun(cli, tmp_path, plugins):
    rrd = tmp_path / "p.rrd"
    p = cli("run", "compare", *SETS, "--json", "--save", str(rrd))
    assert p.returncode == 0, p.stderr
    metrics = json.loads(p.stdout)["metrics"]
    assert metrics["smith"]["ise_q"] > 0 and metrics["proposed"]["ise_q"] > 0
    assert "/local/smith/x1/a" in rrread.entity_paths(rrd)


# A plug-in in the workers of a sweep (forked by the local pool, spawned by Dask): in
# tests/test_sweep.py::test_sweep_rows_equal_single_runs, whose sweeps run smith beside
# compare's methods, its rows equal to its single runs.


def test_plugin_registry_guards_names(cli, plugins):
    with pytest.raises(ValueError, match="built-in"):
        registry.register_observer("proposed", lambda cfg, model: None)
    p = cli("run", "compare", "--set", "local.methods=proposed,smyth", "--headless")
    assert p.returncode == 2 and "unknown method 'smyth'" in p.stderr
    p = cli("run", "compare", "--set", "local.plugins=no.such.module", "--headless")
    assert p.returncode == 2 and "cannot import 'no.such.module'" in p.stderr
