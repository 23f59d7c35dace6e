"""The package's shape: one namespace, light imports, presets that extend, names in one place."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import telerecon as tr
from telerecon import cli, palette
from telerecon.config import ConfigError, apply_overrides, load_scenario
from telerecon.local.registry import BUILT_IN, methods

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("telerecon", "remote", "local", "channel", "robot", "assets", "scenarios", "tests",
           "benchmarks", "scripts")
BARE = re.compile(r"^\s*(from|import)\s+(robot|remote|channel|local|assets|scenarios)\b", re.M)


def test_no_module_imports_a_bare_top_level_name():
    # a bare `import local` would load a second copy of the module from the source tree
    offenders = [str(p.relative_to(ROOT)) for f in FOLDERS for p in (ROOT / f).rglob("*.py")
                 if BARE.search(p.read_text())]
    assert offenders == []


# the package, its CLI and config import nothing heavy: tests/test_imports.py's
# test_the_package_cli_and_config_import_nothing_heavy (every import, by -X importtime)


def test_public_api_names():
    assert tr.run.__module__ == "telerecon.api"
    assert tr.sweep.__module__ == "telerecon.api"
    assert tr.register_observer.__module__ == "telerecon.local.registry"
    assert callable(tr.Viewer) and callable(tr.scenario)
    with pytest.raises(AttributeError):
        tr.no_such_name  # noqa: B018


def test_paper_scripts_run_nothing_on_import(capsys):
    import importlib

    for name in ("paper_fig2_4", "paper_fig5_7", "paper_fig8", "paper_fig9"):
        mod = importlib.import_module(f"telerecon.scenarios.{name}")
        assert callable(mod.main)
    assert capsys.readouterr().out == ""


# ---------------------------------------------------------------------- presets


def test_extend_merges_tables_and_inherits_cases(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('[scenario]\nextend = "ideal"\n[channel]\ndelay = 1.5\n'
                    '[cases]\n"sim.seed" = [0, 1]\n')
    child = tmp_path / "child.toml"
    child.write_text('[scenario]\nname = "kid"\nextend = "base.toml"\n[local]\nKp = 3.0\n')
    sc = load_scenario(str(child))
    ideal = load_scenario("ideal").config
    assert sc.name == "kid"
    assert sc.config.channel.delay == 1.5  # from base.toml
    assert sc.config.local.Kp == 3.0  # its own
    assert sc.config.local.alpha == ideal.local.alpha  # from ideal, through base.toml
    assert sc.config.sim.gravity == ideal.sim.gravity
    assert sc.cases == {"sim.seed": [0, 1]}


def test_extend_in_a_circle_is_an_error(tmp_path):
    (tmp_path / "a.toml").write_text('[scenario]\nextend = "b.toml"\n')
    (tmp_path / "b.toml").write_text('[scenario]\nextend = "a.toml"\n')
    with pytest.raises(ConfigError, match="circle"):
        load_scenario(str(tmp_path / "a.toml"))
    (tmp_path / "c.toml").write_text('[scenario]\nextend = "nothere"\n')
    with pytest.raises(ConfigError, match="unknown scenario 'nothere'"):
        load_scenario(str(tmp_path / "c.toml"))


def test_the_paper_presets_differ_from_ideal_only_where_they_say():
    from telerecon.local.registry import BASELINES, PAPER

    ideal = load_scenario("ideal").config
    compare = load_scenario("compare").config
    assert (compare.channel.delay, compare.local.Kp) == (1.0, 1.0)
    assert apply_overrides(ideal, {"channel.delay": 1.0, "local.Kp": 1.0,
                                   "local.methods": [*PAPER, *BASELINES]}) == compare
    hard = load_scenario("hard").config
    assert (hard.nominal.m_a, hard.disturbance.amplitude, hard.smdo.lambda3) == (0.5, 0.02, 300)


# ---------------------------------------------------------------------- one list of names


def test_enum_fields_are_checked_in_one_place():
    with pytest.raises(ConfigError, match=r"smdo.variant must be 'printed' or 'k_scaled', "
                                          r"got 'kscaled'; did you mean 'k_scaled'\?"):
        apply_overrides(tr.Config(), {"smdo.variant": "kscaled"})
    with pytest.raises(ConfigError, match="local.cascade_input must be 'held' or 'predicted'"):
        apply_overrides(tr.Config(), {"local.cascade_input": "guess"})


def test_method_names_come_from_the_registry():
    assert methods()[:len(BUILT_IN)] == BUILT_IN
    with pytest.raises(ConfigError, match="unknown method 'magic'"):
        apply_overrides(tr.Config(), {"local.methods": ["magic"]})


def test_every_method_has_its_own_stable_colour():
    builtin = [palette.method_color(m) for m in BUILT_IN]
    assert len(set(builtin)) == len(builtin)
    assert palette.RECEIVED_COLOR not in builtin and palette.TRUE_COLOR not in builtin
    plugins = [f"plugin{i}" for i in range(len(palette.PLUGIN_COLORS))]
    run = palette.method_colors([*BUILT_IN, *plugins])
    assert len(set(run.values())) == len(run)  # distinct within a run
    assert palette.method_colors(list(reversed(plugins))) == {m: run[m] for m in
                                                               reversed(plugins)}
    assert palette.method_color("smith") == palette.method_color("smith")
    assert palette.method_color("smith") in palette.PLUGIN_COLORS


# ---------------------------------------------------------------------- defects


def test_a_per_joint_observer_gain_prints_in_the_table(capsys):
    code = cli.main(["run", "compare", "--headless", "--set", "sim.T=1.5", "--set",
                     "local.Kp=[1.0, 2.0]", "--set", "local.methods=proposed"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "Kp = [1, 2]" in out.out


def test_the_first_sample_event_is_the_first_arrival_on_a_packet_link(tmp_path):
    from telerecon.rrread import read_text_logs

    rrd = tmp_path / "lossy.rrd"
    sets = {"sim.T": 2.0, "sim.gravity": 0.0, "channel.delay": 0.5, "channel.jitter": 0.05,
            "channel.loss": 0.5, "channel.loss_burst": 20.0, "local.methods": ["proposed"]}
    res = tr.run("compare", sets, viewer=tr.Viewer(save=str(rrd)))[0]
    first = int(np.flatnonzero(res.local.valid)[0])
    logs = [row for row in read_text_logs(rrd, "events") if "first sample" in row[2]]
    assert len(logs) == 1
    t_arrival = res.remote.t[first]
    assert t_arrival > 0.5  # the jittery link delivered later than d, where the old event sat
    assert logs[0][0] == pytest.approx(t_arrival)
    sent = t_arrival - res.local.age[first] * 0.001
    assert f"sent at t = {sent:g} s" in logs[0][2]


def test_naive_baselines_show_or_extrapolate_the_received_sample():
    sets = {"sim.T": 3.0, "sim.gravity": 0.0, "channel.delay": 0.5, "channel.jitter": 0.02,
            "local.methods": ["hold", "extrapolate"]}
    res = tr.run("compare", sets)[0]
    loc, dt = res.local, res.config.sim.dt
    got = loc.valid
    assert got.any() and not got.all()
    np.testing.assert_array_equal(loc.x1["hold"][got], loc.q_d[got])
    np.testing.assert_array_equal(loc.x2["hold"][got], loc.qd_d[got])
    a = loc.age[got][:, None] * dt
    np.testing.assert_array_equal(loc.x1["extrapolate"][got], loc.q_d[got] + a * loc.qd_d[got])
    q0 = np.array(res.config.sim.q0)
    np.testing.assert_array_equal(loc.x1["extrapolate"][~got], np.tile(q0, ((~got).sum(), 1)))
    # constant velocity over half a second beats showing the old sample on this arm
    assert res.metrics["extrapolate"]["ise_q"] < res.metrics["hold"]["ise_q"]
