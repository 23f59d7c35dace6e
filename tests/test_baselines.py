"""The naive baselines (hold, extrapolate, extrapolate2) on hand-computed cases.

In process: the stage gets hand-made ``received`` chunks (a parabola, a line,
lost, duplicated and late samples), and one real run checks it through the
pipeline, the registry and the palette.
"""

import itertools

import numpy as np
import pytest

import telerecon as tr
from telerecon.local.baselines import ORDERS, Extrapolation
from telerecon.local.registry import BASELINES, BUILT_IN

DT = 0.001


def received(f, fd, sent, n_steps, k0=0):
    """What the link hands over at steps k0 .. k0 + n_steps - 1: the sample sent at
    step ``sent[k]`` (-1: none yet) of the motion q = f(t), qd = fd(t)."""
    sent = np.asarray(sent)
    k = k0 + np.arange(n_steps)
    valid = sent >= 0
    ts = np.where(valid, sent, 0) * DT
    mask = valid[:, None]
    return {"valid": valid, "age": np.where(valid, k - sent, 0).astype(np.int64),
            "q": np.where(mask, f(ts), 0.0), "qd": np.where(mask, fd(ts), 0.0),
            "eta_hat": np.zeros((n_steps, 2)), "tau_hat": np.zeros((n_steps, 2))}


# q(t) = c0 + c1 t + c2 t^2 / 2 per joint, and a line
C0, C1, C2 = np.array([0.3, -0.2]), np.array([0.5, 1.5]), np.array([-2.0, 0.7])


def parabola(t):
    t = np.asarray(t)[:, None]
    return C0 + C1 * t + 0.5 * C2 * t**2


def parabola_d(t):
    return C1 + C2 * np.asarray(t)[:, None]


def line(t):
    return C0 + C1 * np.asarray(t)[:, None]


def line_d(t):
    return C1 + 0 * np.asarray(t)[:, None]


def constant_delay(n_steps, D):
    k = np.arange(n_steps)
    return np.where(k >= D, k - D, -1)


def truth(f, n_steps):
    return f(np.arange(n_steps) * DT)


def test_the_names_are_the_registry_baselines():
    assert tuple(ORDERS) == BASELINES and set(BASELINES) <= set(BUILT_IN)


def test_a_parabola_is_extrapolated_exactly_by_extrapolate2_only():
    n, D = 3000, 700
    rx = received(parabola, parabola_d, constant_delay(n, D), n)
    q, qd = truth(parabola, n), truth(parabola_d, n)
    out = {m: Extrapolation(o, DT, [0.1, 0.1], [0.0, 0.0]).step(rx) for m, o in ORDERS.items()}
    # from the second sample on (t >= d + dt) extrapolate2 has its acceleration: exact
    np.testing.assert_allclose(out["extrapolate2"].x1[D + 1:], q[D + 1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["extrapolate2"].x2[D + 1:], qd[D + 1:], rtol=0, atol=1e-12)
    # with one sample only it is extrapolate (acc = 0); before any, the initial guess
    np.testing.assert_array_equal(out["extrapolate2"].x1[D], out["extrapolate"].x1[D])
    np.testing.assert_array_equal(out["extrapolate2"].x1[:D], np.tile([0.1, 0.1], (D, 1)))
    np.testing.assert_array_equal(out["extrapolate2"].x2[:D], np.zeros((D, 2)))
    # extrapolate misses by c2 d^2 / 2 exactly, hold by c1 d + c2 (2 t d - d^2) / 2
    d = D * DT
    np.testing.assert_allclose(q[D:] - out["extrapolate"].x1[D:], np.tile(0.5 * C2 * d * d,
                                                                          (n - D, 1)), atol=1e-12)
    t = np.arange(D, n)[:, None] * DT
    np.testing.assert_allclose(q[D:] - out["hold"].x1[D:],
                               C1 * d + 0.5 * C2 * (2 * t * d - d * d), atol=1e-12)


def test_a_line_is_extrapolated_exactly_by_both_extrapolations():
    n, D = 2000, 400
    rx = received(line, line_d, constant_delay(n, D), n)
    q = truth(line, n)
    for order in (1, 2):
        out = Extrapolation(order, DT, [0, 0], [0, 0]).step(rx)
        np.testing.assert_allclose(out.x1[D:], q[D:], rtol=0, atol=1e-12)
        np.testing.assert_allclose(out.x2[D:], np.tile(C1, (n - D, 1)), rtol=0, atol=1e-12)


def _irregular(n):
    """A faulty link's choice of sample: gaps (loss), a varying age, duplicates held over
    several steps, a late (older) packet never shown, and an outage with nothing usable."""
    rng = np.random.default_rng(3)
    sent = np.full(n, -1)
    newest = -1
    for k in range(n):
        if 600 <= k < 700:  # too old to use (beyond max_age)
            sent[k] = -1
            continue
        cand = k - int(rng.integers(150, 400))
        if rng.random() < 0.3 and cand > newest:  # a packet arrives: the newest is kept
            newest = cand
        sent[k] = newest
    return sent


@pytest.mark.parametrize("chunk", [None, 1, 7, 250])
def test_extrapolate2_is_exact_on_a_faulty_link_and_in_any_chunking(chunk):
    n = 1500
    sent = _irregular(n)
    assert (np.diff(sent[sent >= 0]) == 0).any() and (sent[650] == -1)
    q, qd = truth(parabola, n), truth(parabola_d, n)
    stage = Extrapolation(2, DT, [0.1, 0.1], [0.0, 0.0])
    step = n if chunk is None else chunk
    outs = [stage.step(received(parabola, parabola_d, sent[i:i + step], len(sent[i:i + step]),
                                k0=i)) for i in range(0, n, step)]
    x1 = np.concatenate([o.x1 for o in outs])
    x2 = np.concatenate([o.x2 for o in outs])
    distinct = np.flatnonzero(np.diff(sent[sent >= 0]) != 0)
    # from the second distinct sample on every usable step is exact
    usable = sent >= 0
    second = np.flatnonzero(usable)[distinct[0] + 1]
    ok = usable & (np.arange(n) >= second)
    np.testing.assert_allclose(x1[ok], q[ok], rtol=0, atol=1e-12)
    np.testing.assert_allclose(x2[ok], qd[ok], rtol=0, atol=1e-12)
    # nothing usable: the initial guess, and right after the outage exact again
    np.testing.assert_array_equal(x1[600:700], np.tile([0.1, 0.1], (100, 1)))
    if chunk is not None:  # the chunked run gives the same numbers as one chunk
        whole = Extrapolation(2, DT, [0.1, 0.1], [0.0, 0.0]).step(
            received(parabola, parabola_d, sent, n))
        np.testing.assert_array_equal(x1, whole.x1)
        np.testing.assert_array_equal(x2, whole.x2)


def test_the_acceleration_comes_from_the_last_two_distinct_samples():
    # samples sent at steps 0, 0 (duplicate), 5, 5, 5, 9: velocities 1, 1, 2, 2, 2, 4
    vel = {0: 1.0, 5: 2.0, 9: 4.0}
    sent = np.array([0, 0, 5, 5, 5, 9])
    k = np.array([10, 11, 12, 13, 14, 15])
    rx = {"valid": np.ones(6, bool), "age": k - sent,
          "q": np.zeros((6, 1)), "qd": np.array([[vel[s]] for s in sent])}
    stage = Extrapolation(2, DT, [0.0], [0.0])
    nothing = stage.step({"valid": np.zeros(10, bool), "age": np.zeros(10, np.int64),
                          "q": np.zeros((10, 1)), "qd": np.zeros((10, 1))})
    assert not nothing.x2.any()
    out = stage.step(rx)  # steps 10 .. 15
    acc = [0.0, 0.0, (2 - 1) / (5 * DT), (2 - 1) / (5 * DT), (2 - 1) / (5 * DT),
           (4 - 2) / (4 * DT)]
    a = (k - sent) * DT
    np.testing.assert_allclose(out.x2[:, 0], [vel[s] for s in sent] + a * np.array(acc))


def test_extrapolate2_runs_everywhere_a_method_does():
    d = 0.5
    res = tr.run("compare", {"sim.T": 4.0, "sim.gravity": 0.0, "channel.delay": d,
                             "local.methods": list(BASELINES)})[0]
    m, t = res.metrics, res.remote.t
    assert set(m) >= set(BASELINES)
    assert m["extrapolate"]["ise_q"] < m["hold"]["ise_q"]
    # the second sample carries the start-up's acceleration (the arm leaves rest toward the
    # reference), and extrapolate2 carries it over d: past pi rad the moment it arrives
    acc0 = np.abs(res.remote.qd[1] - res.remote.qd[0]).max() / res.config.sim.dt
    assert 0.5 * acc0 * d * d > np.pi
    assert m["extrapolate2"]["diverged_at"] == pytest.approx(d + res.config.sim.dt)
    # once the start-up has passed, the second order helps on this smooth reference
    late = t >= 3 * d
    err = {k: ((res.remote.q - res.local.x1[k])[late] ** 2).sum() for k in BASELINES}
    assert err["extrapolate2"] < err["extrapolate"] < err["hold"]


# Machado, Oliveira & Fernandes (2009) colour-vision-deficiency matrices, severity 1
CVD = {"normal": np.eye(3),
       "protan": [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216],
                  [-0.003882, -0.048116, 1.051998]],
       "deutan": [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413],
                  [-0.011820, 0.042940, 0.968881]],
       "tritan": [[1.255528, -0.076749, -0.178779], [-0.078411, 0.930809, 0.147602],
                  [0.004733, 0.691367, 0.303900]]}


def _lab(rgb, cvd):
    c = np.asarray(rgb, float) / 255
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    lin = np.clip(np.asarray(CVD[cvd]) @ lin, 0, 1)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                    [0.0193, 0.1192, 0.9505]]) @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


@pytest.mark.parametrize("method", ["hold", "extrapolate2"])
def test_hold_and_extrapolate2_have_colours_of_their_own_under_colour_blindness(method):
    from telerecon import palette

    mine = palette.method_color(method)
    others = [palette.method_color(m) for m in BUILT_IN if m != method]
    # the true arm's near-black and the report's black true lines, the reference, the sample
    others += [palette.TRUE_COLOR, (0, 0, 0), palette.REF_COLOR, palette.RECEIVED_COLOR]
    # some Okabe-Ito pairs are only 7 apart (twin/reference); these keep 30 from all of
    # them in every vision (hold's old black was 11 from the true arm's colour)
    worst = min(np.linalg.norm(_lab(mine, v) - _lab(o, v))
                for o, v in itertools.product(others, CVD))
    assert worst > 30


@pytest.mark.parametrize("preset", ["compare", "delay_sweep", "hard", "arm3_ideal", "arm7_hard"])
def test_every_comparison_preset_runs_the_baselines(preset):
    from telerecon.config import load_scenario

    assert set(BASELINES) <= set(load_scenario(preset).config.local.methods)


def test_the_hard_preset_says_the_smdo_gains_its_table_prints():
    from telerecon.cli import format_table
    from telerecon.config import load_scenario

    sc = load_scenario("hard")
    sm = sc.config.smdo
    gains = ", ".join(f"{v:g}" for v in (sm.lambda1, sm.lambda2, sm.lambda3, sm.lambda4,
                                         sm.lambda5))
    res = tr.run("hard", {"sim.T": 2.5, "local.methods": ["hold"]})
    head = format_table(sc.name, sc.description, res).splitlines()[2]
    # both name the reading and the same gains, which are not the paper's printed ones
    assert f"SMDO {sm.variant} reading, l = {gains}," in head
    assert f"{sm.variant} reading with searched gains l = {gains}" in sc.description
    assert (sm.lambda1, sm.lambda3) != (0.3, 0.3)
