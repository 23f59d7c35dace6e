"""The clock-offset estimator: synthetic exchanges with known clocks, and real UDP processes."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from telerecon.channel import ClockSync, offsets


def exchanges(theta: float, n: int = 20000, period: float = 1e-3, up: float = 1e-4,
              down: float = 2e-3, outliers: float = 0.02, drift: float = 0.0, seed: int = 0):
    """``n`` exchanges between a local clock (true time) and a remote clock ``theta + (1+drift) t``.

    One-way delays are exponential with means ``up`` and ``down`` (s), asymmetric;
    the remote holds each command 0..1 ms before its reply; a fraction
    ``outliers`` of the exchanges waits 20..200 ms more on one leg (a queue; 70 %
    of them on the way down).
    Returns t1..t4 and the true offset at each exchange's local mid-time.
    """
    rng = np.random.default_rng(seed)
    t1 = 1000.0 + period * np.arange(n)  # a monotonic clock does not start at 0
    u = rng.exponential(up, n)
    w = rng.exponential(down, n)
    hit = rng.random(n) < outliers
    extra = rng.uniform(0.02, 0.2, n) * hit
    on_up = rng.random(n) < 0.3  # queues build more often on the way back
    u = u + extra * on_up
    w = w + extra * ~on_up
    resid = rng.uniform(0.0, 1e-3, n)

    def remote(t):
        return theta + (1.0 + drift) * t

    t2 = remote(t1 + u)
    t3 = remote(t1 + u + resid)
    t4 = t1 + u + resid + w
    true = theta + drift * (t1 + t4) / 2
    return t1, t2, t3, t4, true


def feed(sync: ClockSync, t1, t2, t3, t4) -> np.ndarray:
    """Add every exchange; the estimate after each (s)."""
    est = np.empty(len(t1))
    for k in range(len(t1)):
        assert sync.add(t1[k], t2[k], t3[k], t4[k])
        est[k] = sync.offset
    return est


@pytest.mark.parametrize("theta", [5.0, -3.7])
def test_constant_offset_within_a_millisecond_despite_asymmetry_and_outliers(theta):
    t1, t2, t3, t4, true = exchanges(theta)
    sync = ClockSync(window=64)
    est = feed(sync, t1, t2, t3, t4)
    err = np.abs(est - theta)[64:]  # once the window has filled; before, see the bound below
    print(f"\ntheta={theta:+} s: max |error| {err.max() * 1e6:.1f} us, "
          f"median {np.median(err) * 1e6:.1f} us, over {len(err)} exchanges "
          f"(first exchange alone: {abs(est[0] - theta) * 1e6:.1f} us)")
    assert err.max() < 1e-3
    # far better than the bound asked for: the minimum delay over 64 is tens of us
    assert np.median(err) < 1e-4
    # the guarantee: one-way delays are non-negative, so the error is within delay / 2
    sync2 = ClockSync(window=64)
    for k in range(len(t1)):
        sync2.add(t1[k], t2[k], t3[k], t4[k])
        assert abs(sync2.offset - theta) <= sync2.delay / 2 + 1e-12
    # what an average would give: the mean asymmetry (0.95 ms) plus the outliers' (0.44 ms)
    theta_k, _ = offsets(t1, t2, t3, t4)
    assert abs(theta_k.mean() - theta) > 1e-3
    assert sync.samples == len(t1) and sync.rejected == 0


def test_a_window_of_one_is_the_raw_exchange():
    """The filter is what buys the accuracy: window=1 gives each exchange's own error."""
    t1, t2, t3, t4, _ = exchanges(5.0, n=2000)
    est = feed(ClockSync(window=1), t1, t2, t3, t4)
    np.testing.assert_array_equal(est, offsets(t1, t2, t3, t4)[0])
    assert np.abs(est - 5.0).max() > 1e-3


def test_a_jittery_link_needs_a_longer_window():
    """docs/LIVE.md's jitter of 0.2 s one way: the minimum of 64 exchanges still carries ms of it.

    The error is about half the smallest delay in the window, ~ jitter / (2 window)
    for exponential jitter; a window of ~1 s of exchanges brings it under 1 ms.
    """
    t1, t2, t3, t4, _ = exchanges(5.0, n=20000, down=0.2, outliers=0.0, seed=5)
    short, long_ = ClockSync(window=64), ClockSync(window=1024)
    err_s = np.abs(feed(short, t1, t2, t3, t4) - 5.0)[1024:]
    err_l = np.abs(feed(long_, t1, t2, t3, t4) - 5.0)[1024:]
    print(f"\njitter 0.2 s down: |error| median {np.median(err_s) * 1e6:.0f} us, max "
          f"{err_s.max() * 1e6:.0f} us with 64; median {np.median(err_l) * 1e6:.0f} us, max "
          f"{err_l.max() * 1e6:.0f} us with 1024")
    assert err_s.max() > 1e-3
    assert err_l.max() < 1e-3


def test_the_minimum_is_over_the_last_window_exchanges_only():
    sync = ClockSync(window=3)

    # (theta, delta) by construction: t1 = k, t2 = t3, t4 = t1 + delta, theta = t2 - t1 - delta/2
    def add(k, theta, delta):
        t2 = k + theta + delta / 2
        assert sync.add(k, t2, t2, k + delta)

    add(0, 1.0, 0.010)
    add(1, 2.0, 0.001)  # the minimum
    add(2, 3.0, 0.005)
    assert (sync.offset, sync.delay) == pytest.approx((2.0, 0.001), abs=1e-12)
    add(3, 4.0, 0.008)
    assert (sync.offset, sync.delay) == pytest.approx((2.0, 0.001), abs=1e-12)
    add(4, 5.0, 0.009)  # exchange 1 leaves the window: the smallest of 2, 3, 4
    assert (sync.offset, sync.delay) == pytest.approx((3.0, 0.005), abs=1e-12)
    add(5, 6.0, 0.005)  # a tie: the newer one
    assert (sync.offset, sync.delay) == pytest.approx((6.0, 0.005), abs=1e-12)


def test_known_asymmetry_is_corrected():
    """A fixed delay on one leg biases every exchange alike; given, it is taken out."""
    theta, d_down = 5.0, 0.25  # the paper's setting: delay on the feedback path only
    t1, t2, t3, t4, _ = exchanges(theta, n=3000)
    t4 = t4 + d_down
    plain, known = ClockSync(), ClockSync(asymmetry=d_down)
    feed(plain, t1, t2, t3, t4)
    feed(known, t1, t2, t3, t4)
    assert abs(plain.offset - (theta - d_down / 2)) < 1e-3  # biased by half, as documented
    assert abs(known.offset - theta) < 1e-3


def test_drift_over_60_s_and_a_30_s_gap():
    """50 ppm: the filter tracks it while exchanges come; the drift model bridges a gap."""
    ppm = 50e-6
    t1, t2, t3, t4, true = exchanges(5.0, n=6000, period=0.01, drift=ppm, seed=3)
    assert t4[-1] - t1[0] > 59.9
    model, plain = ClockSync(drift_window=20.0), ClockSync()
    est_m, est_p = feed(model, t1, t2, t3, t4), feed(plain, t1, t2, t3, t4)
    t_end = t4[-1]
    true_end = 5.0 + ppm * t_end
    for sync in (model, plain):
        print(f"\nend of 60 s, drift_window={sync.drift_window}: error "
              f"{(sync.estimate_at(t_end) - true_end) * 1e6:+.1f} us, "
              f"drift {sync.drift * 1e6:.2f} ppm")
        assert abs(sync.estimate_at(t_end) - true_end) < 1e-3
    assert np.abs(est_m - true)[64:].max() < 1e-3 and np.abs(est_p - true)[64:].max() < 1e-3
    assert abs(model.drift - ppm) < 5e-6 and plain.drift == 0.0
    # no exchange for 30 s (the remote was away): only the drift model stays within 1 ms
    t_gap = t_end + 30.0
    true_gap = 5.0 + ppm * t_gap
    print(f"after a 30 s gap: error {(model.estimate_at(t_gap) - true_gap) * 1e6:+.1f} us "
          f"with the drift model, {(plain.estimate_at(t_gap) - true_gap) * 1e6:+.1f} us without")
    assert abs(model.estimate_at(t_gap) - true_gap) < 1e-3
    assert abs(plain.estimate_at(t_gap) - true_gap) > 1e-3


def test_drift_model_without_drift_stays_near_zero():
    t1, t2, t3, t4, _ = exchanges(-3.7, n=6000, period=0.01, seed=4)
    sync = ClockSync(drift_window=20.0)
    feed(sync, t1, t2, t3, t4)
    assert abs(sync.drift) < 2e-6
    assert abs(sync.estimate_at(t4[-1] + 30.0) + 3.7) < 1e-3


def test_garbage_is_rejected_counted_and_changes_nothing():
    sync = ClockSync(max_delay=1.0)
    assert sync.offset is None and sync.delay is None and sync.estimate_at(1.0) is None
    with pytest.raises(RuntimeError, match="no clock exchange"):
        sync.age(1.0, 1.0)
    bad = [(math.nan, 5.0, 5.0, 0.001), (0.0, math.inf, 5.0, 0.001),
           (0.0, 5.0, 5.0, -math.inf), (0.0, 5.0, math.nan, 0.001),   # non-finite
           (0.0, 5.0, 4.999, 0.001),                                   # t3 before t2
           (0.0, 5.0, 5.0, -0.001),                                    # t4 before t1
           (0.0, 5.0, 5.5, 0.1),                                       # negative delay
           (0.0, 5.0, 5.0, 2.0)]                                       # delay above 1 s
    for ex in bad:
        assert sync.add(*ex) is False
    assert sync.rejected == len(bad) and sync.samples == 0 and sync.offset is None
    assert sync.reasons == {"non-finite": 4, "t3 before t2": 1, "negative delay": 2,
                            "delay above max_delay": 1}
    assert sync.add(10.0, 15.0005, 15.0006, 10.0011)  # delay 1 ms, offset 5.0
    assert sync.offset == pytest.approx(5.0, abs=1e-12)
    before = (sync.offset, sync.delay, sync.samples)
    for ex in bad:
        sync.add(*ex)
    assert (sync.offset, sync.delay, sync.samples) == before
    assert sync.rejected == 2 * len(bad)
    # rounding below the tolerance is not garbage
    assert sync.add(11.0, 16.0, 16.0, 11.0 - 5e-7)
    st = sync.stats()
    assert st["samples"] == 2 and st["rejected"] == 16 and st["reasons"]["non-finite"] == 8


def test_age_uses_the_estimate():
    sync = ClockSync()
    sync.add(10.0, 15.0005, 15.0006, 10.0011)
    # a sample stamped 14.9 on the remote clock is 10.2 - (14.9 - 5) = 0.3 s old at local 10.2
    assert sync.age(14.9, 10.2) == pytest.approx(0.3, abs=1e-12)


@pytest.mark.parametrize("kw", [{"window": 0}, {"window": 2.5}, {"window": True},
                                {"tolerance": -1e-6}, {"tolerance": math.nan},
                                {"max_delay": 0.0}, {"max_delay": math.nan},
                                {"asymmetry": math.inf}, {"drift_window": 0.0},
                                {"drift_window": math.inf}])
def test_bad_parameters_are_refused(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        ClockSync(**kw)


def test_vectorised_equals_scalar_bit_for_bit_and_broadcasts():
    t1, t2, t3, t4, _ = exchanges(5.0, n=500, seed=7)
    theta, delta = offsets(t1, t2, t3, t4)
    assert theta.dtype == np.float64 and theta.shape == delta.shape == (500,)
    for k in range(500):
        one = ClockSync(window=1)
        one.add(t1[k], t2[k], t3[k], t4[k])
        assert one.offset == theta[k] and one.delay == delta[k]
    th, de = offsets(0.0, [5.0, 6.0], 5.0, 0.002)
    np.testing.assert_allclose(th, [4.999, 5.499], rtol=0, atol=1e-12)
    np.testing.assert_allclose(de, [0.002, 1.002], rtol=0, atol=1e-12)


def test_seeded_runs_agree_bit_for_bit():
    runs = []
    for _ in range(2):
        sync = ClockSync(drift_window=5.0)
        est = feed(sync, *exchanges(5.0, n=3000, period=0.005, drift=2e-5, seed=11)[:4])
        runs.append((est, sync.drift))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    other = feed(ClockSync(), *exchanges(5.0, n=3000, seed=12)[:4])
    assert not np.array_equal(other, runs[0][0])  # the seed does matter


# -- real UDP sockets, two real processes ---------------------------------------------

REMOTE = textwrap.dedent("""
    import random, socket, struct, sys, time
    offset, seed, queue = float(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    rng = random.Random(seed)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(20.0)
    print(s.getsockname()[1], flush=True)
    clock = lambda: time.monotonic() + offset   # this "host" boots `offset` s apart
    while True:
        data, peer = s.recvfrom(64)
        t2 = clock()
        if data == b"stop":
            break
        (t1,) = struct.unpack("<d", data)
        time.sleep(rng.uniform(0.0, 0.001))     # residence: the next state packet
        t3 = clock()
        if rng.random() < queue:                # stamped, then queued on the way down
            time.sleep(rng.uniform(0.001, 0.008))
        s.sendto(struct.pack("<ddd", t1, t2, t3), peer)
""")


#: the remote clocks' offsets (s) of the test below, one remote process each
OFFSETS = (5.0, -3.7)


@pytest.fixture(scope="module")
def udp_exchanges():
    """300 exchanges with each remote of :data:`OFFSETS`, both at once (a round asks both,
    then stamps each reply as it comes): offset -> (ClockSync, raw offsets, echoes ok,
    all added, the remote's exit status)."""
    import select
    import socket

    children = {o: subprocess.Popen([sys.executable, "-c", REMOTE, repr(o), "1", "0.8"],
                                    stdout=subprocess.PIPE, text=True) for o in OFFSETS}
    socks = {}
    out = {}
    try:
        for o, child in children.items():
            socks[o] = sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.connect(("127.0.0.1", int(child.stdout.readline())))
        syncs = {o: ClockSync(window=64) for o in OFFSETS}
        raw = {o: [] for o in OFFSETS}
        echoed = dict.fromkeys(OFFSETS, True)
        added = dict.fromkeys(OFFSETS, True)
        of = {s.fileno(): o for o, s in socks.items()}
        for _ in range(300):
            t1 = {}
            for o, sock in socks.items():
                t1[o] = time.monotonic()
                sock.send(struct.pack("<d", t1[o]))
            waiting = set(of)
            while waiting:
                ready = select.select(list(waiting), [], [], 5.0)[0]
                assert ready, "a remote did not answer"
                for fd in ready:
                    o = of[fd]
                    data = socks[o].recv(64)
                    t4 = time.monotonic()  # stamped on arrival, before any work
                    waiting.discard(fd)
                    e1, t2, t3 = struct.unpack("<ddd", data)
                    echoed[o] &= e1 == t1[o]  # the echo is the t1 we sent
                    added[o] &= syncs[o].add(t1[o], t2, t3, t4)
                    raw[o].append(((t2 - t1[o]) + (t3 - t4)) / 2)
        for sock in socks.values():
            sock.send(b"stop")
        for o, child in children.items():
            out[o] = (syncs[o], raw[o], echoed[o], added[o], child.wait(timeout=10))
    finally:
        for sock in socks.values():
            sock.close()
        for child in children.values():
            if child.poll() is None:
                child.kill()
                child.wait()
            child.stdout.close()
    return out


@pytest.mark.process
@pytest.mark.realtime
@pytest.mark.parametrize("offset", OFFSETS)
def test_real_processes_over_udp_loopback(offset, udp_exchanges):
    """A remote process whose clock is ``offset`` s off answers over UDP; the estimate is < 1 ms.

    Most replies wait 1..8 ms after being stamped (asymmetric queueing), which an
    average would turn into an error of ~2 ms; the minimum-delay filter does not.
    """
    sync, raw, echoed, added, code = udp_exchanges[offset]
    assert echoed and added and code == 0
    err = sync.offset - offset
    print(f"\nUDP loopback, remote clock {offset:+} s: estimate {sync.offset:+.9f} s, "
          f"error {err * 1e6:+.1f} us, delay behind it {sync.delay * 1e6:.1f} us; "
          f"the mean of the raw offsets is off by {(np.mean(raw) - offset) * 1e6:+.0f} us")
    assert abs(err) < 1e-3
    assert abs(err) <= sync.delay / 2 + 1e-9
    assert abs(np.mean(raw) - offset) > 1e-3  # the queueing was real, and the filter mattered
    assert sync.samples == 300 and sync.rejected == 0


@pytest.mark.parametrize("seed", range(20))
def test_the_drift_slope_is_scipys_theil_sen_bit_for_bit(seed):
    """clocksync's hand-written slope (kept for the live tick's budget) is scipy's estimator."""
    from scipy.stats import theilslopes

    from telerecon.channel.clocksync import _theil_sen

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 17))
    x = 1e5 + np.sort(rng.uniform(0, 20, n)) if seed % 2 else rng.uniform(-5, 5, n)
    if seed % 3 == 0 and n > 2:
        x[1] = x[0]  # a tie in x: that pair has no slope
    y = 3.2 + 5e-5 * x + rng.normal(0, 1e-4, n)
    assert _theil_sen(list(x), list(y)) == float(theilslopes(y, x).slope)


def test_online_local_ages_with_the_offset_of_the_tick_not_of_the_arrival():
    """The unit under the clock test: stamps stay on the sender's clock."""
    from telerecon import scenario
    from telerecon.channel import wire
    from telerecon.local.online import OnlineLocal

    cfg = scenario("ideal").config
    live = OnlineLocal(cfg, epoch=0.0, max_age=600)
    live.offset = None  # --clock sync before the first exchange
    z = np.zeros(2)

    def sample(seq, t_remote):
        return wire.state(1, seq, t_remote, t_remote, 0.0, 0.0, -1, z + 0.1, z, z, z)

    assert live.feed(sample(0, 5.100))  # the remote's clock is 5 s ahead
    assert not live.step(0.3).valid[0]  # its age cannot be known yet: not used
    live.offset = 4.0  # a first, poor estimate: the sample looks 0.8 s in the future
    c = live.step(0.301)
    assert c.valid[0] and c.age[0] == 0 and live.stats.future == 1
    live.offset = 5.0  # refined: the same sample is re-aged, 0.202 s old
    assert live.step(0.302).age[0] == 202
    assert live.feed(sample(1, 5.250))  # newer on the remote's clock: used, not "reordered"
    assert live.step(0.303).age[0] == 53
    assert live.feed(sample(2, 5.200))  # older than the one in use: reordered
    assert live.stats.reordered == 1 and live.step(0.304).age[0] == 54
    assert live.stats.delivered == 3
