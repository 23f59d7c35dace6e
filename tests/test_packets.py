"""The packet link: arrivals per model on a known seed, nothing used before it arrives."""

import numpy as np
import pytest

from telerecon.channel import ConstantDelay, LinkModel, PacketChannel
from telerecon.config import Config, apply_overrides
from telerecon.engine import observe, simulate_remote

DT = 0.001
N = 20_000


def _run(model: LinkModel, chunks=(N,), seed=3, max_age=5000):
    ch = PacketChannel(model, DT, max_age, np.random.default_rng(seed)).record()
    x = np.arange(N, dtype=float)[:, None] * np.ones((1, 2))  # the payload is its send step
    outs, start = [], 0
    for n in chunks:
        outs.append(ch.step({"q": x[start:start + n]}))
        start += n
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    return ch, out


def _first_arrival(ch):
    first = {}
    for s, a in ch.arrivals:
        first[s] = min(a, first.get(s, a))
    return first


def test_constant_link_equals_constant_delay_bit_for_bit():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(N, 2))
    a = ConstantDelay(700)
    b = PacketChannel(LinkModel(delay=0.7), DT, 700, np.random.default_rng(1))
    for lo, hi in ((0, 1), (1, 5000), (5000, N)):
        oa, ob = a.step({"q": x[lo:hi]}), b.step({"q": x[lo:hi]})
        for k in ("q", "valid", "age"):
            np.testing.assert_array_equal(oa[k], ob[k])


def test_constant_delay_on_the_packet_path_gives_the_same_observers():
    base = apply_overrides(Config(), {"sim.T": 6.0, "sim.gravity": 0.0, "channel.delay": 1.0})
    packets = apply_overrides(base, {"channel.rate": 1000.0})  # one packet per step
    assert base.channel.is_constant and not packets.channel.is_constant
    r = simulate_remote(base)
    la, lb = observe(base, r), observe(packets, r)
    for m in base.local.methods:
        np.testing.assert_array_equal(la.x1[m], lb.x1[m])


@pytest.mark.parametrize("chunks", [(N,), (1, 999, 7000, 12000)])
def test_sinusoidal_delay_arrivals(chunks):
    m = LinkModel(delay=1.0, amplitude=0.2, frequency=0.5)
    ch, _ = _run(m, chunks)
    s = np.array([p[0] for p in ch.arrivals])
    a = np.array([p[1] for p in ch.arrivals])
    expected = s + np.ceil((1.0 + 0.2 * np.sin(0.5 * s * DT)) / DT - 1e-9)
    np.testing.assert_array_equal(a, expected)
    assert ch.stats.lost == 0 and ch.stats.sent == N


def test_jitter_never_negative_and_has_its_mean():
    ch, _ = _run(LinkModel(delay=0.5, jitter=0.05))
    extra = np.array([(a - s) * DT - 0.5 for s, a in ch.arrivals])
    assert extra.min() >= 0
    assert extra.mean() == pytest.approx(0.05 + DT / 2, rel=0.05)
    assert ch.stats.reordered > 0  # 50 ms of jitter at 1 kHz reorders packets


def test_fifo_holds_packets_behind_slower_ones():
    ch, out = _run(LinkModel(delay=0.5, jitter=0.05, reorder=False))
    arr = [a for _, a in sorted(ch.arrivals)]
    assert all(x <= y for x, y in zip(arr, arr[1:], strict=False))
    assert ch.stats.reordered == 0


@pytest.mark.parametrize(("loss", "burst"), [(0.1, 1.0), (0.3, 1.0), (0.3, 5.0), (0.5, 20.0)])
def test_loss_rate_and_burst_length(loss, burst):
    ch, _ = _run(LinkModel(delay=0.2, loss=loss, loss_burst=burst), seed=7)
    got = np.zeros(N, bool)
    got[[s for s, _ in ch.arrivals]] = True
    lost = ~got[: N - 1000]  # the last packets are still in flight when the run ends
    assert lost.mean() == pytest.approx(loss, abs=0.03)
    # the counters agree with the packets seen: a packet arrives 200 steps after it is sent
    stats = ch.stats.to_dict(DT)
    assert stats["delivered"] == got.sum() and not got[N - 200:].any()
    early = int((~got[: N - 200]).sum())  # lost for sure: they would have arrived
    assert early <= stats["lost"] <= early + 200
    assert 0 < stats["in_flight"] <= 200  # at most the packets of the last 0.2 s
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    bursts = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    expect = 1 / (1 - loss) if burst == 1 else burst  # Bernoulli bursts are geometric
    assert bursts.mean() == pytest.approx(expect, rel=0.15)


def test_duplicates_are_counted_and_harmless():
    ch, out = _run(LinkModel(delay=0.3, jitter=0.01, duplicate=0.2))
    assert ch.stats.duplicated == pytest.approx(0.2 * N, rel=0.1)
    from collections import Counter

    early = Counter(s for s, _ in ch.arrivals if s < N - 1000)  # sent early enough to arrive
    assert len(early) == N - 1000 and max(early.values()) == 2
    assert sum(v == 2 for v in early.values()) == pytest.approx(0.2 * (N - 1000), rel=0.1)


@pytest.mark.parametrize("model", [LinkModel(delay=0.5), LinkModel(delay=0.5, jitter=0.1),
                                   LinkModel(delay=1.0, amplitude=0.2, frequency=0.5),
                                   LinkModel(delay=0.5, loss=0.3, loss_burst=5, jitter=0.02),
                                   LinkModel(delay=0.5, jitter=0.05, reorder=False,
                                             duplicate=0.1)])
def test_no_sample_is_used_before_it_arrives(model):
    ch, out = _run(model, chunks=(3, 3997, 16000))
    first = _first_arrival(ch)
    k = np.flatnonzero(out["valid"])
    sent = k - out["age"][k]
    np.testing.assert_array_equal(out["q"][k, 0], sent)  # the payload of that very packet
    assert all(first[s] <= kk for s, kk in zip(sent.tolist(), k.tolist(), strict=True))
    # and it is the newest one that had arrived
    newest = -1
    by_arrival = sorted(ch.arrivals, key=lambda p: p[1])
    j = 0
    for step in range(N):
        while j < len(by_arrival) and by_arrival[j][1] <= step:
            newest = max(newest, by_arrival[j][0])
            j += 1
        if out["valid"][step]:
            assert step - out["age"][step] == newest
    assert not out["valid"][: int(model.delay / DT)].any()


@pytest.fixture(scope="module")
def proposed():
    """The proposed observer over three links; one plant run for all.  On 40 s, past a
    whole period of q_rb (31 s) and its peak error (at 2-3 s), not the paper's 100 s: the
    ratios asserted below were 1.006 (lossy, bound 1.5) and 1.061 (varying, bound 2) on
    100 s and are 1.006 and 1.069 here, the peak 0.147 (bound 0.3) on both."""
    from telerecon.engine import Case, run_cases

    base = {"sim.T": 40.0, "sim.gravity": 0.0, "channel.delay": 1.0, "local.Kp": 1.0,
            "local.methods": ["proposed"]}
    links = {"clean": {}, "lossy": {"channel.loss": 0.3, "channel.loss_burst": 10.0},
             "varying": {"channel.delay_amplitude": 0.2, "channel.delay_frequency": 0.5}}
    res = run_cases([Case(k, {}, apply_overrides(Config(), {**base, **v}))
                     for k, v in links.items()])
    assert res[0].remote is res[1].remote is res[2].remote
    return {r.label: r.metrics["proposed"] for r in res}


def test_bursty_loss_of_30_percent_keeps_the_error_bounded(proposed):
    clean, lossy = proposed["clean"], proposed["lossy"]
    assert not lossy["diverged"]
    assert lossy["ise_q"] < 1.5 * clean["ise_q"]
    assert lossy["peak_q_err"] < 0.3


def test_remark3_time_varying_delay_keeps_the_observer_convergent(proposed):
    const, varying = proposed["clean"], proposed["varying"]
    assert not const["diverged"] and not varying["diverged"]
    assert varying["ise_q"] < 2 * const["ise_q"]
    assert varying["ise_q"] != const["ise_q"]


def test_link_statistics_reach_run_json():
    cfg = apply_overrides(Config(), {"sim.T": 4.0, "sim.gravity": 0.0, "channel.delay": 0.5,
                                     "channel.loss": 0.2, "channel.jitter": 0.02})
    from telerecon.engine import Case, run_cases

    link = run_cases([Case("", {}, cfg)])[0].metrics["link"]
    assert link["sent"] == 4000
    # in flight at the end: the packets of the last 0.5 s (and a few jittered ones), less the
    # 20 % lost
    assert 0.7 * 500 < link["in_flight"] < 600
    assert 0.15 < link["lost"] / 4000 < 0.25
    assert link["max_age_s"] >= 0.5 and link["reordered"] > 0


def test_forward_link_delays_the_reference_the_remote_follows():
    from telerecon.engine import Case, run_cases
    from telerecon.remote import PaperReference

    base = {"sim.T": 10.0, "sim.gravity": 0.0, "channel.delay": 1.0,
            "local.methods": ["proposed", "twin"]}
    now = run_cases([Case("", {}, apply_overrides(Config(), base))])[0]
    late = run_cases([Case("", {}, apply_overrides(Config(), {**base,
                                                              "channel.forward.delay": 0.5}))])[0]
    # at step k the remote follows the command sent at step k - 500, as sent (at its own
    # time (k - 500) dt, not k dt - 0.5: another float at a tenth of the steps)
    k = np.arange(len(late.remote.t))
    expected, _ = PaperReference()(np.maximum(k - 500, 0) * 0.001)
    np.testing.assert_array_equal(late.remote.q_ref, expected)
    assert not np.array_equal(late.remote.q, now.remote.q)
    # the twin knows the forward delay it commands through, and stays as good
    assert late.metrics["twin"]["ise_q"] < 2 * now.metrics["twin"]["ise_q"] + 1e-6


def test_forward_packet_link_delivers_commands_late_and_lossy():
    from telerecon.engine import Case, run_cases
    from telerecon.remote import PaperReference

    cfg = apply_overrides(Config(), {"sim.T": 6.0, "sim.gravity": 0.0, "channel.delay": 0.5,
                                     "channel.forward.delay": 0.3,
                                     "channel.forward.loss": 0.3,
                                     "channel.forward.loss_burst": 20.0,
                                     "local.methods": ["twin"]})
    res = run_cases([Case("", {}, cfg)])[0]
    t = res.remote.t
    sent, _ = PaperReference()(t)
    q_ref = res.remote.q_ref
    # never ahead of what was sent 0.3 s earlier; held (repeated) through the bursts
    first = np.searchsorted(t, 0.3 - 1e-9)
    np.testing.assert_array_equal(q_ref[:first], np.broadcast_to(sent[0], q_ref[:first].shape))
    for i in range(first, len(t), 97):
        k = i - 300
        # the value in use is one that was sent at or before t - 0.3 s
        assert any(np.array_equal(q_ref[i], sent[j]) for j in range(max(0, k - 2000), k + 1))
    held = np.all(q_ref[1:] == q_ref[:-1], axis=1).mean()
    assert held > 0.2  # 30 % of the commands lost, in bursts: the remote holds the last one
    assert not res.metrics["twin"]["diverged"]


@pytest.mark.parametrize(("chunk", "T", "delay"), [(1, 1.25, 0.5), (777, 3.0, 1.0)])
def test_packet_link_runs_are_the_same_in_any_chunking(chunk, T, delay):
    """One-step chunks (a Python pass per step) on a 0.5 s delay and 1.25 s: past 2d, so
    the metrics' settled part is compared too."""
    from telerecon.config import load_scenario
    from telerecon.engine import run_scenario

    sc = load_scenario("compare", {"sim.T": T, "channel.delay": delay, "sim.gravity": 0.0,
                                   "channel.jitter": 0.05, "channel.loss": 0.3,
                                   "channel.loss_burst": 4.0, "channel.duplicate": 0.1,
                                   "channel.rate": 200.0,
                                   "local.methods": ["proposed", "twin"]})
    one, many = run_scenario(sc)[0], run_scenario(sc, chunk=chunk)[0]
    for m in ("proposed", "twin"):
        np.testing.assert_array_equal(one.local.x1[m], many.local.x1[m])
    np.testing.assert_array_equal(one.local.age, many.local.age)
    assert one.metrics == many.metrics
    assert one.metrics["twin"]["peak_q_err"] is not None  # T > 2d: the settled part seen
