"""The reproduction report, on a short horizon: every file it promises, numbers = run --json."""

import json
import subprocess
import sys

import pytest

from telerecon.report import FAIR_DELAYS, GRAVITY, METHODS, VARIANTS

FILES = ["REPRODUCTION.md", "reproduction.json", "fig2_torque.png", "fig2_tuned.png",
         "fig3_angles.png", "fig4_velocities.png", "fig5_e2.png", "fig6_eps1.png",
         "fig7_eps2.png", "fig8_delays.png", "fig9_methods.png"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    p = subprocess.run([sys.executable, "-m", "telerecon", "report", "--out", str(out), "--set",
                        "sim.T=8"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    return out, json.loads((out / "reproduction.json").read_text())


def test_writes_every_file(report):
    out, _ = report
    for f in FILES:
        assert (out / f).is_file() and (out / f).stat().st_size > 500, f
    assert not list(out.glob(".*partial*"))
    text = (out / "REPRODUCTION.md").read_text()
    for f in FILES[2:]:
        assert f"]({f})" in text
    assert "telerecon report --set sim.T=8" in text and "mujoco 4." in text


@pytest.mark.parametrize("g", GRAVITY)
@pytest.mark.parametrize("variant", VARIANTS)
def test_table1_numbers_equal_run_json(report, g, variant):
    out, numbers = report
    run = numbers["runs"][f"compare/g={g:g},{variant}"]
    assert run["preset"] == "compare"
    args = [sys.executable, "-m", "telerecon", "run", "compare", "--json", "--headless"]
    for k, v in run["set"].items():
        args += ["--set", f"{k}={json.dumps(v) if not isinstance(v, str) else v}"]
    p = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    metrics = json.loads(p.stdout)["metrics"]
    assert metrics == run["metrics"]
    # and the markdown quotes them
    text = (out / "REPRODUCTION.md").read_text()
    for m in METHODS:
        met = metrics[m]
        shown = (f"diverged at {met['diverged_at']:.1f} s" if met["diverged"]
                 else f"{met['ise_q']:.4g}")
        assert shown in text


def test_fair_comparison_covers_every_cell(report):
    _, numbers = report
    cells = {(f["gravity"], f["delay"], f["method"]) for f in numbers["fair"]}
    assert cells == {(g, d, m) for g in GRAVITY for d in FAIR_DELAYS for m in METHODS}
    for f in numbers["fair"]:
        assert f["tried"] == 10
        assert (f["best_ise"] is None) == (f["converged"] == 0)


def test_tuned_smdo_gains_beat_the_printed_ones(report):
    _, numbers = report
    for g, t in numbers["tuned_smdo"].items():
        assert t["best"]["rel"] <= t["printed"], g
        assert t["evaluated"] == 2 * 4 * 5 * 4
