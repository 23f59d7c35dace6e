"""Memory that does not grow with T: metrics accumulated chunk by chunk, trajectories only
where the caller keeps them, and runs that cannot fit refused up front."""

import json
import subprocess
import sys

import pytest

import telerecon as tr
from telerecon.cache import RemoteCache
from telerecon.config import ConfigError, load_scenario
from telerecon.engine import kept_bytes, run_cases, scenario_cases
from telerecon.metrics import MethodScore, method_metrics


def _compare(T: float, delay: float = 1.0):
    # the disturbance and a packet link make every chunk boundary matter
    return load_scenario("compare", {"sim.T": T, "channel.delay": delay,
                                     "disturbance.amplitude": 0.05, "sim.gravity": 0.0,
                                     "channel.jitter": 0.05, "channel.loss": 0.1})


@pytest.fixture(scope="module")
def compare():
    return _compare(4.0)


@pytest.mark.parametrize(("T", "delay", "chunks"), [(4.0, 1.0, (None, 333, 1024)),
                                                    (1.25, 0.5, (1,))])
def test_streamed_metrics_equal_the_batch_ones_bit_for_bit(T, delay, chunks):
    """Chunks of one step (a Python pass per step) on a 0.5 s delay and 1.25 s: the
    settled part [2d, T] of the metrics is seen there too, as it is on 4 s."""
    sc = _compare(T, delay)
    batch = tr.run(sc)[0]
    assert batch.metrics["proposed"]["peak_q_err"] is not None  # T > 2d
    for chunk in chunks:
        lean = tr.run(sc, chunk=chunk, keep=False)[0]
        assert lean.remote is None and lean.local is None
        assert lean.metrics == batch.metrics, chunk


def test_method_score_adds_chunks_like_one_pass(compare):
    res = tr.run(compare)[0]
    cfg, r = res.config, res.remote
    x1, x2 = res.local.x1["proposed"], res.local.x2["proposed"]
    whole = method_metrics(r.t, r.q, r.qd, x1, x2, cfg.sim.dt, cfg.channel.delay, 3.14)
    sc = MethodScore(cfg.sim.dt, cfg.channel.delay, 3.14)
    for a, b in [(0, 7), (7, 7), (7, 1500), (1500, 3999), (3999, len(r.t))]:
        sc.add(r.t[a:b], r.q[a:b], r.qd[a:b], x1[a:b], x2[a:b])
    assert sc.result() == whole
    assert whole["peak_q_err"] is not None  # T = 4 s > 2d: the settled part was seen


def test_divergence_time_survives_chunking():
    sc = load_scenario("ideal", {"sim.T": 12.0})  # proposed diverges at 8.68 s
    batch = tr.run(sc)[0].metrics["proposed"]
    lean = tr.run(sc, chunk=500, keep=False)[0].metrics["proposed"]
    assert batch["diverged"] and lean == batch


def test_a_cache_still_gets_the_remote_trajectory_when_nothing_else_is_kept(tmp_path, compare):
    first = tr.run(compare, cache=str(tmp_path), keep=False)[0]
    again = tr.run(compare, cache=str(tmp_path), keep=False)[0]
    assert first.remote_source == "simulated" and again.remote_source == "disk"
    assert again.metrics == first.metrics


def test_a_run_that_cannot_fit_is_refused_up_front_with_an_estimate():
    sc = load_scenario("ideal", {"sim.T": 1e6})
    with pytest.raises(ConfigError, match=r"1,000,000,000 steps.*GB.*available"):
        tr.run(sc)
    need = kept_bytes(scenario_cases(sc))
    assert need > 1e11  # 1e9 steps of several hundred bytes each
    assert kept_bytes(scenario_cases(sc), chunked=True) == 2 * need  # chunks + their concat
    assert kept_bytes(scenario_cases(sc), keep=False) == 0
    with pytest.raises(ConfigError, match="remote trajectory for the cache"):
        run_cases(scenario_cases(sc), keep=False, cache=RemoteCache())


_PEAK = r"""
import json, re, sys
import telerecon as tr
T, keep, chunk = float(sys.argv[1]), sys.argv[2] == "keep", int(sys.argv[3]) or None
res = tr.run("ideal", {"sim.T": T}, keep=keep, chunk=chunk)[0]
# VmHWM is this program's own peak: ru_maxrss would also count the forked test process's
hwm = re.search(r"VmHWM:\s+(\d+) kB", open("/proc/self/status").read()).group(1)
print(json.dumps({"rss_kb": int(hwm), "hgp": res.metrics["hgp"]["ise_q"]}))
"""


def _peaks(*runs: tuple[float, str, int]) -> list[dict]:
    """Each run in its own process (its own peak RSS), all at once."""
    procs = [subprocess.Popen([sys.executable, "-c", _PEAK, *map(str, run)],
                              stdout=subprocess.PIPE, text=True) for run in runs]
    outs = [p.communicate()[0] for p in procs]
    assert all(p.returncode == 0 for p in procs)
    return [json.loads(o) for o in outs]


@pytest.mark.process
def test_peak_memory_of_a_lean_run_does_not_grow_with_T():
    # lean runs in chunks of 4096 steps: 15 and 59 chunks, so both peaks hold the same chunks
    # in flight (the command line's STREAM_CHUNK makes the same true from two chunks on)
    short, long, kept_short, kept_long = _peaks((60.0, "lean", 4096), (240.0, "lean", 4096),
                                                (60.0, "keep", 0), (240.0, "keep", 0))
    runs = (short, long, kept_short, kept_long)
    # 180 s more of `ideal`, kept: 180,000 steps of a remote and a local trajectory
    kept = kept_bytes(scenario_cases(load_scenario("ideal", {"sim.T": 180.0})))
    assert kept > 50e6
    grown = (long["rss_kb"] - short["rss_kb"]) * 1024
    assert grown < 0.05 * kept, (runs, kept)
    assert long["hgp"] > short["hgp"] > 0  # the long run did run longer
    assert kept_long["hgp"] == long["hgp"] and kept_short["hgp"] == short["hgp"]
    # the estimate the refusal uses is what keeping really costs (a batch run also holds the
    # received samples and the observers' inputs, so somewhat more)
    kept_grown = (kept_long["rss_kb"] - kept_short["rss_kb"]) * 1024
    assert 0.7 * kept < kept_grown < 2 * kept, (runs, kept)


def test_a_lean_run_of_one_case_runs_its_plant_ahead_with_the_same_numbers():
    """A lean run of one case is cut into PIPELINE_CHUNKS chunks, its plant simulated on a
    thread of its own one chunk ahead of the observers; the metrics are the batch run's
    bit for bit, with the disturbance and a packet link making every boundary matter."""
    import threading

    from telerecon.engine import PIPELINE_CHUNKS, PIPELINE_MIN_STEPS, Case
    from telerecon.remote.pipeline import RemotePipeline

    # just long enough for PIPELINE_CHUNKS chunks of PIPELINE_MIN_STEPS (32.8 s; was 40 s)
    T = PIPELINE_CHUNKS * PIPELINE_MIN_STEPS * 0.001 + 0.2
    cfg = load_scenario("compare", {"sim.T": T, "disturbance.amplitude": 0.05,
                                    "channel.jitter": 0.05, "channel.loss": 0.1}).config
    cases = [Case("", {}, cfg)]
    batch = run_cases(cases)[0]
    starts, threads = [], set()
    step = RemotePipeline.step

    def spy(self, n):
        threads.add(threading.get_ident())
        return step(self, n)

    RemotePipeline.step = spy
    try:
        lean = run_cases(cases, keep=False, on_chunk=lambda i, s, r, loc: starts.append(s))[0]
    finally:
        RemotePipeline.step = step
    assert len(starts) == PIPELINE_CHUNKS and starts == sorted(starts)
    assert threads and threading.get_ident() not in threads  # not on the caller's thread
    assert lean.metrics == batch.metrics
