"""What ``adaptive`` identifies, beside the remote's truth: the data path, the Rerun series
(read back from the .rrd) and the metrics."""

import json

import numpy as np
import pytest
from conftest import run_cli

import telerecon as tr
from telerecon import rrread
from telerecon.config import apply_overrides, load_scenario
from telerecon.engine import (
    ObserverFault,
    _checked_step,
    kept_bytes,
    observe,
    run_cases,
    scenario_cases,
    score,
    simulate_remote,
)
from telerecon.local.adaptive import NP, PARAMETER_NAMES, true_parameters
from telerecon.local.observers import ObserverChunk
from telerecon.local.pipeline import LocalChunk, LocalPipeline
from telerecon.metrics import ParamScore, param_metrics
from telerecon.robot.regressor import base_parameters
from telerecon.rrlog import blueprint_entities, param_parts

SET = ("--set", "local.methods=adaptive,twin", "--set", "sim.T=6")
OVERRIDES = {"local.methods": ["adaptive", "twin"], "sim.T": 6.0}
PARTS = param_parts(PARAMETER_NAMES)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """``telerecon run hard`` with adaptive and twin over 6 s, saved (log.every = 10)."""
    path = tmp_path_factory.mktemp("rrd") / "adaptive.rrd"
    out = run_cli("run", "hard", *SET, "--json", "--save", str(path))
    assert out.returncode == 0, out.stderr
    return path, json.loads(out.stdout)


@pytest.fixture(scope="module")
def api():
    """The same run through the API, trajectories kept."""
    return tr.run("hard", OVERRIDES)[0]


def test_names_are_one_per_identified_value_with_a_unit():
    assert len(PARAMETER_NAMES) == NP == 7
    assert all("[" in n and n.endswith("]") for n in PARAMETER_NAMES)
    assert PARTS == ["pi0", "pi1", "pi2", "pi3", "pi4", "kp_0", "kp_1"]


def test_true_parameters_are_the_simulated_arms():
    cfg = load_scenario("hard").config
    truth = true_parameters(cfg)
    # the bundled MJCF: point masses 1 and 0.5 kg on 0.5 m links (and 1e-12 kg m^2 each)
    np.testing.assert_allclose(truth[:5], base_parameters(1.0, 0.5, 0.5, 0.5, cfg.sim.gravity),
                               rtol=1e-10, atol=0)
    np.testing.assert_array_equal(truth[5:], [cfg.controller.kp] * 2)
    other = apply_overrides(cfg, {"controller.kp": [20.0, 40.0], "sim.gravity": 0.0})
    t2 = true_parameters(other)
    np.testing.assert_array_equal(t2[5:], [20.0, 40.0])
    np.testing.assert_array_equal(t2[3:5], [0.0, 0.0])
    # an MJCF arm, per-body scales: the nominal masses are 0.8 of the truth (one 1.4 more)
    arm7 = load_scenario("arm7_hard", {"nominal.body_mass_scale": {"forearm": 1.4}}).config
    t7 = true_parameters(arm7)
    want = np.full(7, 1 / 0.8)
    want[3] = 1 / (0.8 * 1.4)  # the forearm is the fourth body
    np.testing.assert_allclose(t7[:7], want, rtol=1e-12)
    np.testing.assert_array_equal(t7[7:14], [0.02] * 7)
    np.testing.assert_array_equal(t7[14:], arm7.controller.kp)
    full = true_parameters(apply_overrides(arm7, {"local.adaptive_parameters": "inertial"}))
    assert len(full) == 7 * 10 + 7 + 7 and full[10] == 1.5  # upper_arm's mass (kg)


def test_true_parameters_read_the_remotes_mjcf(tmp_path):
    from importlib.resources import files

    text = files("telerecon.assets").joinpath("two_link_arm.xml").read_text()
    # link a's mass 2 kg at 0.4 m, link b mounted at 0.6 m with 0.3 kg at 0.25 m
    text = text.replace('<inertial pos="0 0 -0.5" mass="1"', '<inertial pos="0 0 -0.4" mass="2"')
    text = text.replace('<body name="link_b" pos="0 0 -0.5">',
                        '<body name="link_b" pos="0 0 -0.6">')
    text = text.replace('<inertial pos="0 0 -0.5" mass="0.5"',
                        '<inertial pos="0 0 -0.25" mass="0.3"')
    path = tmp_path / "arm.xml"
    path.write_text(text)
    cfg = load_scenario("hard", {"robot.mjcf": str(path)}).config
    g = cfg.sim.gravity
    want = [2 * 0.4**2 + 0.3 * 0.6**2, 0.3 * 0.25**2, 0.3 * 0.6 * 0.25,
            (2 * 0.4 + 0.3 * 0.6) * g, 0.3 * 0.25 * g]
    np.testing.assert_allclose(true_parameters(cfg)[:5], want, rtol=1e-9)


def test_the_chunk_carries_the_values_in_use(api):
    cfg = api.config
    params = api.local.params
    assert set(params) == {"adaptive"}  # twin identifies nothing
    p = params["adaptive"]
    assert p.shape == (cfg.steps, NP)
    pipe = LocalPipeline(cfg)
    nominal = pipe.observers["adaptive"].nominal
    # nothing arrives before d (and the filters warm up after): the nominal model in use
    np.testing.assert_array_equal(p[: cfg.delay_steps], np.tile(nominal, (cfg.delay_steps, 1)))
    assert np.any(p[-1] != nominal)  # and it has moved by the end
    # what the observer reports as in use is what it ran on: its model at the end
    obs = pipe.observers["adaptive"]
    remote = simulate_remote(cfg)
    rx = pipe.receive(remote)
    out = obs.step(rx)
    np.testing.assert_array_equal(out.params, p)
    np.testing.assert_array_equal(obs.estimate, obs.used[:5])


def test_chunked_params_are_the_batch_ones_bit_for_bit(api):
    cfg = api.config
    remote = simulate_remote(cfg)
    chunked = observe(cfg, remote, chunk=777)
    np.testing.assert_array_equal(chunked.params["adaptive"], api.local.params["adaptive"])
    # and the metrics, accumulated chunk by chunk, are the batch run's
    res = run_cases(scenario_cases(load_scenario("hard", OVERRIDES)), chunk=777)[0]
    assert res.metrics["adaptive"]["params"] == api.metrics["adaptive"]["params"]


def test_params_of_the_wrong_shape_fail_that_method():
    class Odd:
        def step(self, rx):
            n = len(rx["valid"])
            return ObserverChunk(x1=np.zeros((n, 2)), x2=np.zeros((n, 2)),
                                 params=np.zeros(n))

    rx = {"valid": np.ones(4, bool)}
    with pytest.raises(ObserverFault, match=r"method 'odd' returned params of shape \(4,\)"):
        _checked_step("odd", Odd(), rx, 4, 2)


def test_identification_off_reports_the_nominal_values():
    cfg = load_scenario("hard", {**OVERRIDES, "sim.T": 3.0, "local.adaptive_gain": 0.0}).config
    res = tr.run(cfg)[0]
    p = res.local.params["adaptive"]
    nominal = LocalPipeline(cfg).observers["adaptive"].nominal
    np.testing.assert_array_equal(p, np.tile(nominal, (cfg.steps, 1)))


def test_concat_fills_a_method_that_stopped_with_nan():
    def chunk(n, with_params):
        z = np.zeros((n, 2))
        return LocalChunk(valid=np.ones(n, bool), q_d=z, qd_d=z, eta_d=z,
                          age=np.zeros(n, np.int64), x1={"a": z}, x2={"a": z},
                          params={"a": np.full((n, 3), 1.5)} if with_params else {})

    cat = LocalChunk.concat([chunk(4, True), chunk(2, False), chunk(3, True)])
    assert cat.params["a"].shape == (9, 3)
    assert np.isnan(cat.params["a"][4:6]).all() and (cat.params["a"][[0, 3, 6, 8]] == 1.5).all()


# ---------------------------------------------------------------- the recording


def test_series_are_the_observers_values_and_the_truth(saved, api):
    path, _ = saved
    cfg = api.config
    truth = true_parameters(cfg)
    p = api.local.params["adaptive"]
    every = cfg.log.every
    kept = np.arange(0, cfg.steps, every)
    series = rrread.read_all_scalars(path)
    for k, part in enumerate(PARTS):
        t, v = series[f"/params/adaptive/{part}"]
        assert len(t) == len(kept) == 600
        np.testing.assert_allclose(t, kept * cfg.sim.dt, atol=1e-12)
        np.testing.assert_array_equal(v[:, 0], p[kept, k])  # bit for bit the API's
        tt, vt = series[f"/params/adaptive/{part}/true"]
        np.testing.assert_array_equal(tt, t)
        np.testing.assert_array_equal(vt[:, 0], np.full(len(t), truth[k]))


def test_only_identifying_methods_log_params(saved, tmp_path):
    path, _ = saved
    entities = set(rrread.entity_paths(path))
    assert not any(e.startswith("/params/twin") for e in entities)
    other = tmp_path / "twin.rrd"
    out = run_cli("run", "hard", "--set", "local.methods=twin,proposed", "--set", "sim.T=3",
                  "--json", "--save", str(other))
    assert out.returncode == 0, out.stderr
    assert not any(e.startswith("/params") for e in rrread.entity_paths(other))
    assert not any("parameters" in (v[2] or "") or "identified" in (v[2] or "")
                   for v in rrread.blueprint_views(other))


@pytest.mark.process  # rerun rrd verify: the Rerun SDK's tool, a process
def test_blueprint_has_a_panel_per_parameter_and_the_file_verifies(saved):
    path, _ = saved
    views = rrread.blueprint_views(path)
    panels = [v for v in views if v[2] and v[2].endswith(": identified, true")]
    # (the stored views come back in no particular order)
    assert sorted(v[2].split(":")[0] for v in panels) == sorted(PARAMETER_NAMES)
    entities = set(rrread.entity_paths(path))
    cases = scenario_cases(load_scenario("hard", OVERRIDES))
    named = blueprint_entities(cases, ["a", "b"])
    want = {f"/params/adaptive/{p}{s}" for p in PARTS for s in ("", "/true")}
    assert want <= set(named)
    assert set(named) <= entities, set(named) - entities
    code, line = rrread.verify(path)
    assert code == 0, line


# ---------------------------------------------------------------- the metrics


def _converged_at(t, rel, tol):
    """Brute force: the first t after which rel stays <= tol (None if the last is not)."""
    out = []
    for k in range(rel.shape[1]):
        ok = rel[:, k] <= tol
        if not ok[-1]:
            out.append(None)
            continue
        i = len(ok) - 1
        while i > 0 and ok[i - 1]:
            i -= 1
        out.append(round(float(t[i]), 9))
    return out


def test_metrics_report_final_truth_error_and_convergence(saved, api):
    _, data = saved
    cfg = api.config
    got = data["metrics"]["adaptive"]["params"]
    assert "params" not in data["metrics"]["twin"]
    p = api.local.params["adaptive"]
    truth = true_parameters(cfg)
    assert got["names"] == list(PARAMETER_NAMES)
    assert got["identified"] == p[-1].tolist()
    assert got["true"] == truth.tolist()
    rel = np.abs(p - truth) / np.abs(truth)
    assert got["rel_error"] == rel[-1].tolist()
    t = np.arange(cfg.steps) * cfg.sim.dt
    want = _converged_at(t, rel, 0.05)
    assert got["converged_at"] == want
    # in 6 s some have converged and some not: both branches are exercised
    assert any(c is None for c in want) and any(c is not None for c in want)
    assert all(c is None or c > cfg.channel.delay for c in want)  # nothing before d
    # the batch scorer gives the same
    assert score(cfg, simulate_remote(cfg), api.local)["adaptive"]["params"] == got
    assert api.metrics["adaptive"]["params"] == got


def test_param_score_chunk_by_chunk_is_the_whole():
    rng = np.random.default_rng(3)
    truth = np.array([1.0, -2.0, 0.0])
    n = 500
    vals = truth * (1 + rng.uniform(-0.2, 0.2, (n, 3)) * np.linspace(1, 0, n)[:, None])
    vals[:, 2] = np.where(np.arange(n) < 300, 0.01, 0.0)  # a truth of 0: only 0 is within
    vals[-1, 0] = 5.0  # outside at the very end: never converged
    t = np.arange(n) * 0.01
    whole = param_metrics(["x", "y", "z"], truth, t, vals)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(vals - truth) / np.abs(truth)
    rel[vals == truth] = 0.0
    assert whole["converged_at"] == _converged_at(t, rel, 0.05)
    assert whole["converged_at"][0] is None and whole["converged_at"][2] == 3.0
    assert whole["rel_error"][2] == 0.0
    for cuts in ([1, 2, 499], [250], list(range(0, n, 7)), [300, 301]):
        s = ParamScore(["x", "y", "z"], truth)
        for a, b in zip([0, *cuts], [*cuts, n], strict=True):
            s.add(t[a:b], vals[a:b])
        assert s.result() == whole
    # a truth that is not known: the identified values only
    blind = param_metrics(["x", "y", "z"], None, t, vals)
    assert blind["identified"] == vals[-1].tolist() and blind["converged_at"] is None


# The live local node's chunks (OnlineLocal, concatenated for the logger) carry the same
# params, bit for bit: tests/test_lockstep.py, in the recording of the one live run through
# the three processes (test_a_live_run_saves_one_recording_with_both_sides), and on a
# lossy packet link in threads (test_adaptive_over_a_packet_link_lockstep_equals_run...).


def test_the_memory_estimate_counts_the_params():
    def need(methods):
        return kept_bytes(scenario_cases(load_scenario("hard", {"local.methods": methods})))

    steps = load_scenario("hard").config.steps
    # an adaptive twin holds what a twin holds, and its NP values per step
    assert need(["adaptive"]) - need(["twin"]) == steps * 8 * NP
