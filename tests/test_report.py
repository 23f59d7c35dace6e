"""The reproduction report end to end, on a short horizon: every file, numbers = run --json.

``telerecon report`` and ``telerecon run --json`` run in this process (conftest's ``cli``:
the command line's ``main``): what is checked is the files and the numbers, not a
process's behaviour.  Still about 20 s of simulation and figures: ``slow``, out of
``make test-fast``.
"""

import json

import pytest

from telerecon.local.registry import BASELINES, PAPER
from telerecon.scenarios.reproduction.plan import CLAIMS, FAIR_DELAYS, GRAVITY, VARIANTS
from telerecon.scenarios.reproduction.rules import REPRODUCED, rule_ratio

pytestmark = pytest.mark.slow

FILES = ["REPRODUCTION.md", "reproduction.json", "fig2_torque.png", "fig2_tuned.png",
         "fig3_angles.png", "fig4_velocities.png", "fig5_e2.png", "fig6_eps1.png",
         "fig7_eps2.png", "fig8_delays.png", "fig9_methods.png"]


@pytest.fixture(scope="module")
def report(tmp_path_factory, cli):
    out = tmp_path_factory.mktemp("report")
    p = cli("report", "--out", str(out), "--set", "sim.T=8")
    assert p.returncode == 0, p.stderr
    return out, json.loads((out / "reproduction.json").read_text()), \
        (out / "REPRODUCTION.md").read_text()


def test_writes_every_file(report):
    out, _, text = report
    for f in FILES:
        assert (out / f).is_file() and (out / f).stat().st_size > 500, f
    assert not list(out.glob(".*partial*"))
    for f in FILES[2:]:
        assert f"]({f})" in text
    assert "telerecon report --set sim.T=8" in text and "mujoco 4." in text


def test_table1_numbers_equal_run_json(report, cli):
    _, numbers, text = report
    run = numbers["runs"]["compare/g=0,printed"]
    assert run["preset"] == "compare"
    args = ["run", "compare", "--json", "--headless"]
    for k, v in run["set"].items():
        args += ["--set", f"{k}={json.dumps(v) if not isinstance(v, str) else v}"]
    p = cli(*args)
    assert p.returncode == 0, p.stderr
    metrics = json.loads(p.stdout)["metrics"]
    assert metrics == run["metrics"]
    # the markdown quotes them, and the ratio claim is derived from them
    for m in (*PAPER, *BASELINES):
        met = metrics[m]
        assert (f"diverged at {met['diverged_at']:.1f} s" if met["diverged"]
                else f"{met['ise_q']:.4g}") in text
    ratio = metrics["proposed"]["ise_q"] / metrics["hgp"]["ise_q"]
    claim = next(c for c in numbers["claims"]["g=0,printed"] if c["id"] == "table1_ratio")
    assert claim["ours"] == f"{100 * ratio:.0f} %" and claim["verdict"] == rule_ratio(ratio)


def test_claims_once_per_setting_and_the_tally_counts_them(report):
    _, numbers, text = report
    assert set(numbers["claims"]) == {f"g={g:g},{v}" for g in GRAVITY for v in VARIANTS}
    for name, cl in numbers["claims"].items():
        assert [c["id"] for c in cl] == list(CLAIMS)
        n = sum(c["verdict"] == REPRODUCED for c in cl)
        g, v = name[2:].split(",")
        assert f"| g = {g}, SMDO {v} | {n} of {len(CLAIMS)} |" in text
        # a reason is only given for a claim short of reproduced
        assert all(c["reason"] == "" for c in cl if c["verdict"] == REPRODUCED)


def test_fair_comparison_covers_every_cell(report):
    _, numbers, _ = report
    cells = {(f["gravity"], f["delay"], f["method"]) for f in numbers["fair"]}
    assert cells == {(g, d, m) for g in GRAVITY for d in FAIR_DELAYS
                     for m in (*PAPER, *BASELINES)}
    for f in numbers["fair"]:
        # a baseline has no gain to search: one run
        assert f["tried"] == (1 if f["method"] in BASELINES else 10)
        assert (f["best_ise"] is None) == (f["converged"] == 0)


def test_the_smdo_search_covers_its_whole_grid(report):
    # (the best of a grid that holds the printed gains cannot be worse than them, so
    # that is not asserted: it could not fail)
    _, numbers, _ = report
    for _g, t in numbers["tuned_smdo"].items():
        assert t["evaluated"] == 2 * 4 * 5 * 4
