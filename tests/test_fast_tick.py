"""The live one-tick path (issue 28 item 1) gives the batch path's numbers bit for bit.

``OnlineLocal.step_one`` (what ``telerecon local`` runs each tick: preallocated buffers,
one compiled call per observer, references evaluated in blocks ahead) against
``OnlineLocal.step`` on the same datagrams; the baselines' compiled tick against their
vectorised chunk; the remote's ``RemotePipeline.step_one`` against ``step``; and the
datagrams' encoder against numpy's bytes.  The end-to-end check (``--lockstep`` equals
``run``) is tests/test_lockstep.py.
"""

from __future__ import annotations

from importlib.resources import files

import numpy as np
import pytest

from telerecon import scenario
from telerecon.channel import wire
from telerecon.local.baselines import Extrapolation
from telerecon.local.fasttick import TickReference, is_pure
from telerecon.local.online import OnlineLocal, RecordedReference
from telerecon.remote.pipeline import RemoteChunk, RemotePipeline, sent_reference
from telerecon.remote.reference import LaggedReference, PaperReference, SinesReference

ALL = ["proposed", "no_torque", "hgp", "cascade", "twin", "hold", "extrapolate",
       "extrapolate2"]
#: a recorded reference (numpy interpolates it: the twin's rows come from blocks)
WAVE = str(files("telerecon.scenarios").joinpath("references", "wave.csv"))


def _datagrams(cfg, steps: int) -> list[bytes]:
    rp = RemotePipeline(cfg)
    c = rp.step(steps)
    return [wire.state(7, k, k * cfg.sim.dt, k * cfg.sim.dt, 0.0, 0.0, -1, c.q_m[k], c.qd_m[k],
                       c.eta_hat[k], c.tau_hat[k]) for k in range(steps)]


def _arrivals(steps: int, D: int, seed: int) -> list[list[int]]:
    """Per tick, the samples that arrive: sample k at k + D + jitter, some lost, some
    duplicated, some out of order (ages that vary, a link that goes down)."""
    rng = np.random.default_rng(seed)
    out: list[list[int]] = [[] for _ in range(steps)]
    for k in range(steps):
        if rng.random() < 0.15:
            continue
        if 300 <= k < 420:  # an outage longer than max_age
            continue
        for _ in range(2 if rng.random() < 0.05 else 1):
            a = k + D + int(rng.exponential(3.0))
            if a < steps:
                out[a].append(k)
    return out


def _fed_twice(cfg, seed: int, cfg_b=None):
    """Two local sides of ``cfg`` (the second of ``cfg_b``, if given: other methods) fed
    the same datagrams on the same arrival schedule: yields (i, a, b) at each step i,
    after its arrivals, for ``a.step`` and ``b.step_one`` (or a mix) to be compared."""
    steps = cfg.steps
    grams = _datagrams(cfg, steps)
    arrive = _arrivals(steps, cfg.delay_steps, seed)
    a = OnlineLocal(cfg, exact=True)
    b = OnlineLocal(cfg if cfg_b is None else cfg_b, exact=True)
    for i in range(steps):
        for k in arrive[i]:
            a.feed(grams[k])
            b.feed(grams[k])
        yield i, a, b


@pytest.mark.parametrize("name,sets", [
    ("ideal", {"sim.T": 0.8, "channel.delay": 0.05, "local.max_age": 0.08}),
    ("ideal", {"sim.T": 0.8, "channel.delay": 0.05, "channel.forward.delay": 0.0105,
               "local.max_age": 0.08, "local.torque_input": "tau"}),
    ("arm3_ideal", {"sim.T": 0.6, "channel.delay": 0.04, "local.max_age": 0.08}),
    ("ideal", {"sim.T": 0.8, "channel.delay": 0.05, "local.max_age": 0.08,
               "reference.kind": "file", "reference.file": WAVE}),
])
def test_step_one_equals_step_bit_for_bit(name, sets):
    """Every method's one-tick path against its chunk of one step.  The twin's reference
    rows: evaluated in the group's call (the paper's, sines, lagged), or from the blocks
    Python refills (a recorded reference)."""
    cfg = scenario(name, {**sets, "local.methods": ALL}).config
    for i, a, b in _fed_twice(cfg, 3):
        ca = a.step(np.array([i * cfg.sim.dt]))
        cb = b.step_one(i * cfg.sim.dt)
        assert ca.valid[0] == cb.valid[0] and ca.age[0] == cb.age[0], i
        for f in ("q_d", "qd_d", "eta_d"):
            assert np.array_equal(getattr(ca, f), getattr(cb, f)), (i, f)
        for m in ALL:
            assert np.array_equal(ca.x1[m], cb.x1[m]), (i, m)
            assert np.array_equal(ca.x2[m], cb.x2[m]), (i, m)
    assert a.stats == b.stats
    assert b.stats.link_downs >= 1 and b.stats.reordered + b.stats.delivered > 0
    if b._entry is not None:  # the two-link arm: the group and the baselines in one call
        assert [m for m, _ in b._rest] == ["cascade"]
        blocks = sets.get("reference.kind") == "file"
        assert (len(b._tprog) == 0) == blocks and (b._refa.shape[2] > 1) == blocks


@pytest.mark.parametrize("name,sets", [
    # 7 joints, MuJoCo, nominal masses 20 % light: identifies (and re-anchors) early
    ("arm7_hard", {"sim.T": 1.2, "channel.delay": 0.05, "local.max_age": 0.09,
                   "local.adaptive_every": 5}),
    ("ideal", {"sim.T": 1.5, "channel.delay": 0.05, "local.max_age": 0.09,
               "nominal.mass_scale": 0.8, "local.adaptive_every": 5}),
    # friction its scales cannot model: the estimate falls back to the nominal model at
    # step 526, and the twin takes the nominal twin's state (the compiled call's _sync)
    ("hard_real", {"sim.T": 0.6, "channel.delay": 0.05, "local.max_age": 0.09,
                   "local.adaptive_every": 5}),
])
def test_adaptive_step_one_equals_step_bit_for_bit(name, sets):
    """adaptive's one-tick path (AdaptiveTwin.step_into, one compiled call) against its
    chunk of one step on a link that loses, duplicates, reorders and goes down: estimates
    and parameters, through re-anchorings and a return to the nominal model."""
    methods = ["twin", "adaptive", "proposed"]
    cfg = scenario(name, {**sets, "local.methods": methods}).config
    moved = False
    syncs = 0
    for i, a, b in _fed_twice(cfg, 4):
        ca = a.step(np.array([i * cfg.sim.dt]))
        was = b.observers["adaptive"]._synced
        cb = b.step_one(i * cfg.sim.dt)
        syncs += b.observers["adaptive"]._synced and not was
        for m in methods:
            assert np.array_equal(ca.x1[m], cb.x1[m]), (i, m)
            assert np.array_equal(ca.x2[m], cb.x2[m]), (i, m)
        assert np.array_equal(ca.params["adaptive"], cb.params["adaptive"]), i
        moved |= bool(np.any(cb.params["adaptive"] != b.observers["adaptive"].nominal))
    assert moved  # the identification moved the parameters
    assert b.observers["adaptive"].anchors  # and re-anchored the twin (step_into's _redo)
    assert syncs >= (name == "hard_real")  # and came back to the nominal model's twin
    assert a.stats == b.stats and b.stats.link_downs >= 1


def test_adaptives_nominal_twin_stands_for_the_twin_method():
    """On an MJCF arm ``twin`` beside ``adaptive`` is adaptive's own nominal twin
    (AdaptiveTwin.stands_for): stepped once, its estimates are the twin method's, bit for
    bit those of a local side that runs ``twin`` alone, by chunks and tick by tick."""
    sets = {"sim.T": 0.6, "channel.delay": 0.05, "local.max_age": 0.09,
            "local.adaptive_every": 5}
    both = scenario("arm7_hard", {**sets, "local.methods": ["twin", "adaptive"]}).config
    alone = scenario("arm7_hard", {**sets, "local.methods": ["twin"]}).config
    for i, a, b in _fed_twice(alone, 4, both):
        if i == 0:
            assert b._served == {"twin": "adaptive"} and a._served == {}
            assert b.observers["twin"] is b.observers["adaptive"].plain
        ca = a.step_one(i * alone.sim.dt)
        t = np.array([i * alone.sim.dt])
        cb = b.step(t) if i % 7 == 3 else b.step_one(i * alone.sim.dt)
        assert np.array_equal(ca.x1["twin"], cb.x1["twin"]), i
        assert np.array_equal(ca.x2["twin"], cb.x2["twin"]), i
    assert b.observers["adaptive"].anchors  # adaptive's own twin moved off the nominal one
    assert not np.array_equal(cb.x1["twin"], cb.x1["adaptive"])


def test_adaptive_stands_for_a_twin_only_where_it_is_the_same():
    """Only a twin made as adaptive's nominal twin is (the same loop, gains, torque input,
    state, on the same MjModel) is stood for; never on the two-link arm (adaptive's
    nominal twin runs the base-parameter model) or with identification off."""
    from telerecon.local.pipeline import make_observer

    sets = {"sim.T": 0.5, "channel.delay": 0.05, "local.max_age": 0.09}
    cfg = scenario("arm7_hard", {**sets, "local.methods": ["twin", "adaptive"]}).config
    on = OnlineLocal(cfg)
    ad = on.observers["adaptive"]

    def twin(over=None, model=ad.plain.model):
        c = scenario("arm7_hard", {**sets, **(over or {})}).config
        return make_observer("twin", c, model.clone(), max_age=on.max_age)

    assert ad.stands_for(twin())
    assert not ad.stands_for(twin({"local.twin_Kp": 2.0}))  # another correction gain
    assert not ad.stands_for(twin({"local.assumed_kd": 5.0}))  # another belief of kd
    assert not ad.stands_for(twin({"local.torque_input": "tau"}))
    other = twin(model=on.observers["twin"].model)  # another build's MjModel: not the same
    other.model = type(other.model)(other.model.model.__copy__(), other.model.evaluation)
    assert not ad.stands_for(other)
    for name, over in (("ideal", {}), ("arm7_hard", {"local.adaptive_gain": 0.0})):
        c = scenario(name, {**sets, **over, "local.methods": ["twin", "adaptive"]}).config
        assert OnlineLocal(c)._served == {}



def test_step_one_and_chunks_mixed():
    """A live local that falls behind catches up in a chunk, then goes on tick by tick:
    the observers' state carries across both paths."""
    cfg = scenario("ideal", {"sim.T": 0.5, "channel.delay": 0.03,
                             "local.methods": ALL}).config
    steps = cfg.steps
    grams = _datagrams(cfg, steps)
    arrive = _arrivals(steps, cfg.delay_steps, 5)
    a = OnlineLocal(cfg, exact=True)
    b = OnlineLocal(cfg, exact=True)
    rng = np.random.default_rng(0)
    i = 0
    while i < steps:
        m = int(min(rng.integers(1, 6), steps - i)) if rng.random() < 0.3 else 1
        for j in range(i, i + m):
            for k in arrive[j]:
                a.feed(grams[k])
                b.feed(grams[k])
        ts = (i + np.arange(m)) * cfg.sim.dt
        ca = a.step(ts)
        cb = b.step(ts) if m > 1 else b.step_one(float(ts[0]))
        for meth in ALL:
            assert np.array_equal(ca.x1[meth][-1], cb.x1[meth][-1]), (i, meth)
            assert np.array_equal(ca.x2[meth][-1], cb.x2[meth][-1]), (i, meth)
        i += m


@pytest.mark.parametrize("order", [0, 1, 2])
def test_extrapolation_tick_equals_chunk(order):
    rng = np.random.default_rng(order)
    N, n, dt = 400, 3, 1e-3
    valid = rng.random(N) < 0.8
    age = rng.integers(0, 30, N).astype(np.int64)
    age[~valid] = 0
    qd = np.repeat(rng.normal(size=(N // 4, n)), 4, axis=0)  # samples in use for 4 ticks
    q = rng.normal(size=(N, n))
    a = Extrapolation(order, dt, np.ones(n), -np.ones(n))
    b = Extrapolation(order, dt, np.ones(n), -np.ones(n))
    ca = a.step({"valid": valid, "age": age, "q": q, "qd": qd})
    o1, o2 = np.empty((1, n)), np.empty((1, n))
    for i in range(N):
        rx = {"valid": valid[i:i + 1].copy(), "age": age[i:i + 1].copy(),
              "q": q[i:i + 1].copy(), "qd": qd[i:i + 1].copy()}
        b.step_into(rx, o1, o2)
        assert np.array_equal(o1[0], ca.x1[i]) and np.array_equal(o2[0], ca.x2[i]), i
        if i == N // 2:  # and a chunk in the middle goes on from the ticks' state
            b2 = Extrapolation(order, dt, np.ones(n), -np.ones(n))
            b2._s[:], b2._v[:], b2._has[:], b2._k = b._s, b._v, b._has, b._k
            c2 = b2.step({"valid": valid[i + 1:], "age": age[i + 1:], "q": q[i + 1:],
                          "qd": qd[i + 1:]})
            assert np.array_equal(c2.x1, ca.x1[i + 1:]) and np.array_equal(c2.x2, ca.x2[i + 1:])


def test_tick_reference_rows_are_the_batch_floats():
    dt = 1e-3
    for ref in (PaperReference(), SinesReference((0.1, 0.0), (0.5, 0.2), (1.3, 7.0), (0.0, 1.0)),
                LaggedReference(PaperReference(), 0.0105, dt)):
        assert is_pure(ref)
        for lag in (0.0, 0.0123):
            tr = TickReference(ref, dt, lag, block=64)
            for k in (0, 1, 63, 64, 65, 1000, 12345):
                for A in (None, 0, 1, 7, 2000):
                    t = (k + np.arange(1)) * dt
                    tt = np.maximum(t - lag, 0.0) if A is None else \
                        np.maximum(t - np.array([A]) * dt - lag, 0.0)
                    q, qd = ref(tt)
                    rq, rqd = tr.at(k, A)
                    assert np.array_equal(q, rq) and np.array_equal(qd, rqd), (ref, k, A)
    assert not is_pure(RecordedReference(2, dt, 10))


def test_a_late_reference_row_at_its_one_time_is_the_batch_float():
    """TickReference.late evaluates the sample's reference at its one time, compiled
    (fasttick._ref_at): the floats of each reference's own numpy evaluation, for the
    paper's, seven sines, both kinds of lag, at ages that wander, over an hour of ticks."""
    dt = 1e-3
    rng = np.random.default_rng(5)
    sines = SinesReference(*(tuple(rng.uniform(-2, 2, 7)) for _ in range(4)))
    refs = (PaperReference(), PaperReference(ramp_end=3.0), sines,
            LaggedReference(PaperReference(), 0.0105, dt), LaggedReference(sines, 0.0105, dt),
            LaggedReference(sines, 0.0123))
    ks = np.r_[0, 1, 2000, 2999, 3000, 3001, rng.integers(0, 3_600_000, 400)]
    for ref in refs:
        for lag in (0.0, 0.0123):
            tr = TickReference(ref, dt, lag)
            for k in ks:
                for A in (0, 3, int(rng.integers(1990, 2030)), int(k) + 5):
                    q, qd = tr.late(int(k), A)
                    t = (k + np.arange(1)) * dt
                    tq, tqd = ref(np.maximum(t - np.array([A]) * dt - lag, 0.0))
                    assert np.array_equal(q, tq) and np.array_equal(qd, tqd), (ref, k, A, lag)
            assert tr._prog is not False  # (evaluated at its time, not from blocks)
    assert tr._blocks == {}


@pytest.mark.parametrize("name,sets", [("ideal", {}), ("hard", {}), ("arm7_hard", {}),
                                       ("ideal", {"disturbance.amplitude": 0.3,
                                                  "sim.T": 0.7})])
def test_remote_step_one_equals_step(name, sets):
    cfg = scenario(name, {"sim.T": 0.3, "channel.delay": 0.1, **sets}).config
    a, b = RemotePipeline(cfg), RemotePipeline(cfg)
    ref = sent_reference(cfg)
    steps = cfg.steps
    q_r, qd_r = ref(np.arange(steps) * cfg.sim.dt)
    ca = a.step(steps, (q_r, qd_r))
    rows = []
    k = 0
    while k < steps:  # ticks, and now and then a chunk (a late remote catching up)
        if k % 97 == 50:
            m = min(40, steps - k)
            rows.append(b.step(m, (q_r[k:k + m], qd_r[k:k + m])))
            k += m
            continue
        c = b.step_one(q_r[k], qd_r[k])
        rows.append(RemoteChunk(**{f: v.copy() for f, v in c.arrays().items()}))
        k += 1
    cb = RemoteChunk.concat(rows)
    for f, v in ca.arrays().items():
        assert np.array_equal(v, getattr(cb, f)), f
