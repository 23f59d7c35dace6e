"""The methods beyond the paper: twin, adaptive and cascade. No leak of future samples; limits."""

import dataclasses

import numpy as np
import pytest

from telerecon.config import Config, apply_overrides, load_scenario
from telerecon.engine import RemoteChunk, observe, simulate_remote

ALL = ["proposed", "no_torque", "hgp", "cascade", "twin", "adaptive"]


@pytest.fixture(scope="module")
def hard_short():
    cfg = load_scenario("hard", {"sim.T": 8.0, "channel.delay": 1.0,
                                 "local.methods": ALL}).config
    return cfg, simulate_remote(cfg)


def _perturbed(remote: RemoteChunk, k0: int) -> RemoteChunk:
    """The same remote trajectory up to sample k0, a different one after."""
    rng = np.random.default_rng(1)
    out = {}
    for name, v in remote.arrays().items():  # the measured state is the true one's
        v = v.copy()
        if name != "t":
            v[k0:] += rng.normal(scale=0.05, size=v[k0:].shape)
        out[name] = v
    return RemoteChunk(**out)


@pytest.mark.parametrize("cascade_input", ["held", "predicted"])
def test_no_future_or_undelayed_sample_leaks_in(hard_short, cascade_input):
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.cascade_input": cascade_input})
    k0 = 3000  # t0 = 3 s
    D = cfg.delay_steps
    a = observe(cfg, remote)
    b = observe(cfg, _perturbed(remote, k0), chunk=333)
    for m in ALL:
        # before t0 + d nothing of the change can have arrived: bit for bit the same
        np.testing.assert_array_equal(a.x1[m][: k0 + D + 1], b.x1[m][: k0 + D + 1], err_msg=m)
        np.testing.assert_array_equal(a.x2[m][: k0 + D + 1], b.x2[m][: k0 + D + 1], err_msg=m)
        # and afterwards it does arrive (the test can fail)
        assert np.abs(a.x1[m][k0 + D + 2:] - b.x1[m][k0 + D + 2:]).max() > 1e-6, m


@pytest.mark.parametrize(("stage", "single"), [("proposed", "proposed"), ("hgp", "hgp")])
def test_one_stage_cascade_is_the_single_stage_observer(hard_short, stage, single):
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.cascade_stages": 1, "local.cascade_stage": stage,
                                "local.methods": ["cascade", single]})
    out = observe(cfg, remote)
    np.testing.assert_array_equal(out.x1["cascade"], out.x1[single])
    np.testing.assert_array_equal(out.x2["cascade"], out.x2[single])


def test_one_stage_predicted_cascade_is_the_twin(hard_short):
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.cascade_stages": 1, "local.cascade_input": "predicted",
                                "local.methods": ["cascade", "twin"]})
    out = observe(cfg, remote)
    np.testing.assert_array_equal(out.x1["cascade"], out.x1["twin"])


def test_cascade_splits_the_delay(hard_short):
    from telerecon.local import HeldCascade, PredictedCascade, make_observer
    from telerecon.robot.nominal import build_nominal

    cfg, _ = hard_short
    c = HeldCascade(3, "proposed", build_nominal(cfg), 1000, 0.001, [0, 0], [0, 0], Kp=1.0,
                    alpha=0.4, k=0.1)
    assert c.delays == [334, 333, 333] and sum(c.delays) == 1000
    # the config picks the class
    for cascade_input, cls in (("held", HeldCascade), ("predicted", PredictedCascade)):
        c = apply_overrides(cfg, {"local.cascade_input": cascade_input})
        assert type(make_observer("cascade", c, build_nominal(c))) is cls


@pytest.mark.parametrize("g", [9.81, 0.0])
def test_twin_with_perfect_model_no_disturbance_d0_tracks_to_rounding(g):
    """With d = 0, the true torque on the link, an exact model and no disturbance."""
    cfg = apply_overrides(Config(), {"sim.T": 5.0, "sim.gravity": g, "channel.delay": 0.0,
                                     "local.methods": ["twin"]})
    r = simulate_remote(cfg)
    assert not np.any(r.w)
    # the link carries the plant's real torque instead of the SMDO's estimate
    exact = RemoteChunk(**{**{f.name: getattr(r, f.name) for f in dataclasses.fields(r)},
                           "tau_hat": r.tau})
    out = observe(cfg, exact)
    assert np.abs(out.x1["twin"] - r.q).max() < 1e-9
    assert np.abs(out.x2["twin"] - r.qd).max() < 1e-8
    assert np.abs(r.q - r.q[0]).max() > 0.05


def test_twin_beats_the_paper_where_it_fails(hard_short):
    """On the hard setting (here d = 1 s, 8 s) the single-stage observers fail; the twin holds."""
    from telerecon.engine import score

    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.methods": ["proposed", "twin"]})
    met = score(cfg, remote, observe(cfg, remote))
    assert met["twin"]["diverged"] is False
    assert met["twin"]["peak_q_err"] < 0.05
    assert met["proposed"]["diverged"] or met["proposed"]["ise_q"] > 100 * met["twin"]["ise_q"]
