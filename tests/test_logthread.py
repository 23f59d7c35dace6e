"""Logging off the tick (telerecon/logthread.py): a bounded queue to a logging thread.

In process, no socket: a slow consumer makes the queue drop whole batches and count
them, and never blocks the producer; what the recording holds is what was not
dropped; with a consumer that keeps up nothing is dropped and the .rrd holds what the
synchronous RerunLogger logged (read back with telerecon/rrread.py).
"""

import functools
import threading
import time

import numpy as np
import pytest
import rerun as rr
from conftest import same_scalars

from telerecon import rrread
from telerecon.engine import Case
from telerecon.local.pipeline import LocalChunk
from telerecon.logthread import BoundedWorker, QueuedLogger
from telerecon.remote.pipeline import RemoteChunk
from telerecon.rrlog import Kept, RerunLogger

BATCH = 50  # ticks per call, as the nodes send them


class FakeClock:
    """perf_counter for the logger: 0.02 s a call, the same sequence in both loggers."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 0.02
        return self.t


def _logger(cfg, path):
    rec = rr.RecordingStream("telerecon-test", recording_id=path.stem)
    rec.save(str(path))
    return RerunLogger(rec, [Case("", {}, cfg)], interval_s=0.1, clock=FakeClock()), rec


def _feed(logger, cfg, remote, local, side, parts=False) -> None:
    """What a live node hands its logger (one side each, as one process logs one): 50-tick
    chunks, and on the local side a link event.  With ``parts`` each chunk as two parts
    that the logger joins (``on_remote_parts``, ``on_local_parts``: the nodes' call)."""
    for lo in range(0, cfg.steps, BATCH):
        sl = slice(lo, lo + BATCH)
        halves = (slice(lo, lo + 20), slice(lo + 20, lo + BATCH))
        if side == "remote" and parts:
            logger.on_remote_parts(lo, BATCH, functools.partial(
                RemoteChunk.concat, [remote.slice(h) for h in halves]))
        elif side == "remote":
            logger.on_remote(lo, remote.slice(sl))
        else:
            if parts:
                logger.on_local_parts(lo, BATCH, functools.partial(
                    lambda s, hs: (remote.t[s], LocalChunk.concat(
                        [local.slice(h) for h in hs]), None), sl, halves))
            else:
                logger.on_local(remote.t[sl], local.slice(sl))
            if lo == 1000:
                logger.link_event(lo * cfg.sim.dt, True, 0.6)


def _close(logger, rec):
    logger.flush()
    rec.flush(timeout_sec=10)
    rec.disconnect()


@pytest.mark.parametrize("parts", [False, True])
@pytest.mark.parametrize("side", ["remote", "local"])
def test_a_consumer_that_keeps_up_drops_nothing_and_logs_what_the_old_path_did(logged_run, tmp_path,
                                                                              side, parts):
    cfg, remote, local = logged_run
    old, new = tmp_path / "sync.rrd", tmp_path / "queued.rrd"
    sync, rec = _logger(cfg, old)
    _feed(sync, cfg, remote, local, side)
    _close(sync, rec)
    inner, rec = _logger(cfg, new)
    q = QueuedLogger(inner, capacity=4096)
    assert q.logs is inner.logs  # the logger's own, as a node's callers read them
    _feed(q, cfg, remote, local, side, parts)
    _close(q, rec)
    st = q.stats()
    assert st["samples"] == cfg.steps // cfg.log.every and st["samples_dropped"] == 0
    assert st["batches_dropped"] == 0 and st["batches"] == cfg.steps // BATCH
    assert st["dropped_fraction"] == 0.0 and st["events_dropped"] == 0
    assert q.report(side) is None
    same_scalars(old, new)
    arms = ("world/true", "world/ref") if side == "remote" else ("world/proposed",
                                                                 "world/received")
    for ent in arms:
        sa, sb = rrread.read_strips(old, ent), rrread.read_strips(new, ent)
        assert len(sa) == len(sb) > 0
        for (t1, p1), (t2, p2) in zip(sa, sb, strict=True):
            assert t1 == t2
            np.testing.assert_array_equal(p1, p2)
    if side == "local":
        ev_old, ev_new = (rrread.read_text_logs(p, "events") for p in (old, new))
        assert ev_old == ev_new and any("first sample" in e[2] for e in ev_new)
        assert any("link down" in e[2] for e in ev_new)
        assert rrread.read_scalars(new, "channel/link_up")[1][:, 0].tolist() == [0.0]


class Gate:
    """A consumer that blocks until released (a logger far behind)."""

    def __init__(self):
        self.open = threading.Event()
        self.got = []

    def __call__(self, item):
        self.open.wait(30)
        self.got.append(item)


def test_a_full_queue_refuses_at_once_and_the_producer_never_waits():
    gate = Gate()
    w = BoundedWorker(gate, capacity=8, name="test")
    took = []

    def produce():
        for i in range(1000):
            t0 = time.perf_counter()
            took.append((w.put(i), time.perf_counter() - t0))

    p = threading.Thread(target=produce)
    p.start()
    p.join(10)
    assert not p.is_alive(), "put blocked on a full queue"
    ok = [i for i, (accepted, _) in enumerate(took) if accepted]
    # the queue's 8, and one more once the consumer took the first out (then it blocks)
    assert 8 <= len(ok) <= 9 and ok[:8] == list(range(8))
    assert w.high_water == 8
    gate.open.set()
    assert w.close(10)
    assert gate.got == ok  # what was queued, in order, and nothing else
    assert not w.put(5)  # closed


@pytest.mark.parametrize("parts", [False, True])
def test_a_slow_logger_drops_whole_batches_counts_them_and_records_the_rest(logged_run, tmp_path,
                                                                            parts):
    cfg, remote, local = logged_run
    inner, rec = _logger(cfg, tmp_path / "slow.rrd")
    gate = threading.Event()
    take = inner.take

    def slow_take(kept):  # far behind until the producer is done
        gate.wait(30)
        take(kept)

    inner.take = slow_take
    q = QueuedLogger(inner, capacity=6)
    t0 = time.perf_counter()
    queued = []
    for lo in range(0, cfg.steps, BATCH):
        sl = slice(lo, lo + BATCH)
        queued.append(q.on_remote_parts(lo, BATCH, functools.partial(remote.slice, sl))
                      if parts else q.on_remote(lo, remote.slice(sl)))
    producing = time.perf_counter() - t0
    gate.set()
    _close(q, rec)
    n = len(queued)
    assert n == cfg.steps // BATCH and 6 <= sum(queued) <= 7 and not all(queued)
    st = q.stats()
    per = BATCH // cfg.log.every
    assert st["batches"] == n and st["batches_dropped"] == n - sum(queued)
    assert st["samples"] == n * per and st["samples_dropped"] == (n - sum(queued)) * per
    assert st["dropped_fraction"] == pytest.approx(1 - sum(queued) / n)
    assert st["queue_high_water"] == 6 and st["queue_capacity"] == 6
    note = q.report("remote")
    assert note.startswith("telerecon remote: the Rerun logger fell behind: dropped "
                           f"{st['samples_dropped']} of {st['samples']} kept samples")
    assert producing < 5.0  # 40 chunks taken at once, none waited for the logger
    # the recording holds exactly the batches that were queued
    ref, rec = _logger(cfg, tmp_path / "ref.rrd")
    for k, lo in enumerate(range(0, cfg.steps, BATCH)):
        if queued[k]:
            ref.on_remote(lo, remote.slice(slice(lo, lo + BATCH)))
    _close(ref, rec)
    same_scalars(tmp_path / "ref.rrd", tmp_path / "slow.rrd")


def test_an_error_in_the_logging_thread_is_raised_at_the_end_not_in_a_tick():
    class Broken:
        logs = []

        def remote_rows(self, start, remote):
            return Kept({"t": np.zeros(2)})

        def take(self, kept):
            raise RuntimeError("rerun went away")

        def flush(self):
            pass

    q = QueuedLogger(Broken(), capacity=4)
    assert q.on_remote(0, None) in (True, False)  # the tick goes on
    with pytest.raises(RuntimeError, match="rerun went away"):
        q.flush()


def test_the_note_says_what_was_dropped_and_nothing_when_nothing_was():
    from telerecon.logthread import drop_note

    st = {"samples": 6000, "samples_dropped": 1200, "dropped_fraction": 0.2,
          "events_dropped": 0}
    assert drop_note("telerecon: the local process", st) == (
        "telerecon: the local process: the Rerun logger fell behind: dropped 1200 of 6000 "
        "kept samples (20.0 %) and 0 events from the recording; the run itself was not "
        "affected")
    assert drop_note("x", {**st, "samples_dropped": 0, "dropped_fraction": 0.0}) is None
