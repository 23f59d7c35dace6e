"""The live processes' latency histogram against numpy's percentiles, at every scale."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from telerecon.channel.realtime import Histogram

# latencies from a microsecond to a day, log-uniform, with exact zeros among them
latency = st.one_of(st.just(0.0), st.floats(-6.0, 5.0).map(lambda e: 10.0 ** e))
QUANTILES = (0.0, 0.01, 0.5, 0.9, 0.99, 0.999, 1.0)


def _hist(values) -> Histogram:
    h = Histogram()
    for v in values:
        h.add(v)
    return h


@settings(max_examples=300, deadline=None)
@given(st.lists(latency, min_size=1, max_size=400))
def test_every_quantile_is_within_its_relative_error_of_numpy_s(values):
    h = _hist(values)
    x = np.asarray(values)
    for p in QUANTILES:
        # the sample of rank ceil(p n), which the histogram's quantile stands for
        ref = float(np.percentile(x, 100 * p, method="inverted_cdf"))
        got = h.quantile(p)
        assert abs(got - ref) <= Histogram.REL * ref + Histogram.LO, (p, got, ref)
    s = h.summary_ms()
    assert s["p50_ms"] <= s["p99_ms"] <= s["max_ms"] == round(x.max() * 1e3, 3)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(latency, st.floats(-1.0, 0.0)), min_size=1, max_size=200))
def test_quantiles_never_leave_the_range_seen_and_never_fall_with_p(values):
    # a clock a little ahead gives negative latencies: no relative error bounds them,
    # but the order and the range still hold
    h = _hist(values)
    q = [h.quantile(p) for p in QUANTILES]
    assert q == sorted(q)
    assert min(values) <= q[0] and q[-1] == max(values)


def test_a_median_above_a_second_is_not_a_bin_edge_above_the_maximum():
    # what `telerecon local --json` printed at d = 2 s: p50 4000 ms with a max of 2201 ms
    h = _hist([2.0 + 0.0002 * k for k in range(1001)])
    s = h.summary_ms()
    assert s["max_ms"] == 2200.0
    assert math.isclose(s["p50_ms"], 2100.0, rel_tol=Histogram.REL)
    assert s["p50_ms"] <= s["p99_ms"] <= s["max_ms"]


def test_nothing_added_and_non_finite_values():
    h = _hist([math.nan, math.inf, -math.inf])
    assert h.count == 0 and h.quantile(0.5) is None
    assert h.summary_ms() == {"p50_ms": None, "p99_ms": None, "max_ms": None}
    # bounded memory whatever the run: the bins are fixed
    big = _hist(np.random.default_rng(0).exponential(1e-3, 20_000))
    assert big.bins.size == Histogram.BINS < 3000 and big.count == 20_000
