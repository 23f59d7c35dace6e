"""End to end through the runner: determinism, chunking, simulate once / observe many."""

import numpy as np
import pytest

from telerecon.config import apply_overrides, load_scenario
from telerecon.engine import observe, run_scenario, score, simulate_remote


def _arrays(res):
    r, loc = res.remote, res.local
    out = [r.q, r.qd, r.tau, r.tau_hat, r.eta_hat, loc.q_d]
    return out + [loc.x1[m] for m in loc.x1] + [loc.x2[m] for m in loc.x2]


@pytest.fixture
def noisy(short_cfg):
    return apply_overrides(short_cfg, {"disturbance.amplitude": 0.02, "sim.seed": 7})


def test_same_seed_same_numbers_bit_for_bit(noisy):
    a = simulate_remote(noisy)
    b = simulate_remote(noisy)
    for x, y in zip([a.q, a.qd, a.tau, a.tau_hat], [b.q, b.qd, b.tau, b.tau_hat], strict=True):
        np.testing.assert_array_equal(x, y)
    la, lb = observe(noisy, a), observe(noisy, b)
    assert score(noisy, a, la) == score(noisy, b, lb)


def test_seed_changes_the_disturbance(noisy):
    a = simulate_remote(noisy)
    b = simulate_remote(apply_overrides(noisy, {"sim.seed": 8}))
    assert not np.array_equal(a.w, b.w)
    assert np.abs(a.w).max() <= 0.02 and np.abs(a.w).max() > 0.015


#: the horizons of the runs below, both past 2d (the metrics' settled part is compared too):
#: one-step chunks (a Python pass per step) on a 0.5 s delay and 1.25 s, the others on
#: the preset's 1 s delay and 3 s
HORIZONS = {"one-step": {"sim.T": 1.25, "channel.delay": 0.5}, "3s": {"sim.T": 3.0}}


@pytest.fixture(scope="module")
def batch():
    """The batch runs of ``compare`` on each of HORIZONS."""
    out = {}
    for name, over in HORIZONS.items():
        sc = load_scenario("compare", {**over, "disturbance.amplitude": 0.02})
        out[name] = sc, run_scenario(sc)[0]
    return out


@pytest.mark.parametrize(("chunk", "horizon"), [(1, "one-step"), (97, "3s"), (1000, "3s")])
def test_chunked_run_equals_batch_run(batch, chunk, horizon):
    sc, one = batch[horizon]
    many = run_scenario(sc, chunk=chunk)[0]
    for x, y in zip(_arrays(one), _arrays(many), strict=True):
        np.testing.assert_array_equal(x, y)
    assert one.metrics == many.metrics
    assert one.metrics["proposed"]["peak_q_err"] is not None  # the settled part seen


def test_delays_scenario_simulates_the_plant_once():
    sc = load_scenario("delays", {"sim.T": 7.0})
    res = run_scenario(sc)
    assert [r.config.channel.delay for r in res] == [1.0, 2.0, 3.0]
    assert res[0].remote is res[1].remote is res[2].remote  # one plant trajectory, shared
    # the received samples really are d seconds old
    for r in res:
        D = r.config.delay_steps
        np.testing.assert_array_equal(r.local.q_d[D:], r.remote.q[:-D])


def test_reference_and_pd_law_are_the_papers(short_cfg):
    r = simulate_remote(short_cfg)
    t = r.t
    np.testing.assert_allclose(r.q_ref[:, 0], 0.02 * t)
    np.testing.assert_allclose(r.q_ref[:, 1], 0.5 * np.sin(0.2 * t))
    qd_ref = np.stack([np.full_like(t, 0.02), 0.1 * np.cos(0.2 * t)], axis=1)
    np.testing.assert_allclose(r.tau, 30 * (r.q_ref - r.q) + 10 * (qd_ref - r.qd) + r.w,
                               rtol=0, atol=1e-12)


def test_reference_holds_after_sixty_seconds():
    from telerecon.remote import PaperReference

    q, qd = PaperReference()(np.array([59.0, 60.0, 61.0, 100.0]))
    np.testing.assert_allclose(q[:, 0], [1.18, 1.2, 1.2, 1.2])
    np.testing.assert_allclose(qd[:, 0], [0.02, 0.02, 0.0, 0.0])


def test_divergence_is_reported_with_its_time(short_cfg):
    cfg = apply_overrides(short_cfg, {"local.methods": ["hgp", "proposed"],
                                      "local.hgp_theta": 3.0})
    sc_res = score(cfg, r := simulate_remote(cfg), observe(cfg, r))
    hgp = sc_res["hgp"]
    assert hgp["diverged"] is True
    assert cfg.channel.delay < hgp["diverged_at"] < cfg.sim.T
    assert hgp["ise_q"] is None
    assert sc_res["proposed"]["diverged"] is False
    assert sc_res["proposed"]["ise_q"] > 0


def test_compiled_plant_loop_equals_the_python_loop(noisy):
    """The plant loop calls the C mj_step from numba; the bindings give the same bits."""
    from telerecon.remote import PaperReference, Plant
    from telerecon.robot.mjc import address

    assert address("mj_step") is not None  # the fast path is really in use here
    s = noisy.sim

    def make(compiled):
        return Plant(noisy.robot.mjcf, s.dt, s.gravity, s.q0, s.qd0, 30.0, 10.0,
                     PaperReference(), 0.02, np.random.default_rng(3), compiled=compiled)

    fast, slow = make(True), make(False)
    for n in (1, 999, 2000):
        a, b = fast.step(n), slow.step(n)
        for x, y in ((a.q, b.q), (a.qd, b.qd), (a.tau, b.tau)):
            np.testing.assert_array_equal(x, y)
    assert np.abs(a.q - a.q[0]).max() > 0.01


def test_remote_cache_replays_bit_for_bit(tmp_path):
    from telerecon.engine import RemoteCache

    sc = load_scenario("compare", {"sim.T": 3.0, "disturbance.amplitude": 0.02})
    plain = run_scenario(sc)[0]
    cache = RemoteCache(tmp_path)
    first = run_scenario(sc, cache=cache)[0]
    again = run_scenario(sc, chunk=250, cache=cache)[0]
    fresh = run_scenario(sc, cache=RemoteCache(tmp_path))[0]  # a new process would do this
    assert [first.remote_source, again.remote_source, fresh.remote_source] == \
        ["simulated", "memory", "disk"]
    for res in (first, again, fresh):
        for x, y in zip(_arrays(plain), _arrays(res), strict=True):
            np.testing.assert_array_equal(x, y)
        assert res.metrics == plain.metrics
    # another delay is another local side, not another plant
    other = run_scenario(load_scenario("compare", {"sim.T": 3.0, "disturbance.amplitude": 0.02,
                                                   "channel.delay": 0.5}), cache=cache)[0]
    assert other.remote_source == "memory"
    # a different seed is a different plant
    seeded = run_scenario(load_scenario("compare", {"sim.T": 3.0, "sim.seed": 1}), cache=cache)
    assert seeded[0].remote_source == "simulated"
    assert len(list(tmp_path.glob("*.npz"))) == 2 and not list(tmp_path.glob("*partial*"))
