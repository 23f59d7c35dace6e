"""A live process's logging in a process of its own (telerecon/logproc.py), for real.

The child is a real ``python -m telerecon.logproc`` on a real socket pair, writing a real
.rrd: it records what the synchronous RerunLogger records; a child that lags (stopped
with SIGSTOP) never blocks the parent, which drops whole batches, counts them, and the
recording holds exactly the rest; a child that cannot open its recording is one clear
error; a parent killed with SIGKILL leaves no child behind, and what it had handed over
is in the recording.
"""

import functools
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rerun as rr
from conftest import LOGGED_SETS, same_scalars

from telerecon import rrread
from telerecon.channel.realtime import LiveError
from telerecon.engine import Case
from telerecon.local.node import _logged
from telerecon.logproc import ProcessLogger
from telerecon.remote.pipeline import RemoteChunk
from telerecon.rrlog import RerunLogger

pytestmark = pytest.mark.process
BATCH = 50  # ticks a hand-over, as the nodes send them


def _parts(cfg, remote, local, side, lo):
    """The node's hand-over of ticks ``lo`` ... ``lo + 49``, as two parts the logger joins
    (the nodes' own joins: RemoteChunk.concat, local/node.py's _logged)."""
    halves = (slice(lo, lo + 20), slice(lo + 20, lo + BATCH))
    if side == "remote":
        return functools.partial(RemoteChunk.concat, [remote.slice(h) for h in halves])
    return functools.partial(_logged, [(local.slice(h), remote.t[h], None)
                                       for h in halves], 2, tuple(local.x1), False)


def _feed(logger, cfg, remote, local, side, keep=lambda k: True) -> list[bool]:
    """Every hand-over of a 2 s run to ``logger`` (those ``keep`` says), and a link event
    on the local side; what each call returned."""
    took = []
    for k, lo in enumerate(range(0, cfg.steps, BATCH)):
        if not keep(k):
            continue
        part = _parts(cfg, remote, local, side, lo)
        call = logger.on_remote_parts if side == "remote" else logger.on_local_parts
        took.append(call(lo, BATCH, part))
        if side == "local" and lo == 1000:
            logger.link_event(lo * cfg.sim.dt, True, 0.6)
    return took


def _sync(cfg, remote, local, side, path, keep=lambda k: True):
    """The same hand-overs through the synchronous RerunLogger, into ``path``."""
    rec = rr.RecordingStream("telerecon-test", recording_id=path.stem)
    rec.save(str(path))
    logger = RerunLogger(rec, [Case("", {}, cfg)], interval_s=0.1)
    _feed(logger, cfg, remote, local, side, keep)
    logger.flush()
    rec.flush(timeout_sec=10)
    rec.disconnect()


def test_the_logging_process_records_what_the_synchronous_logger_did(logged_run, tmp_path):
    """Each side's child (the two at once, as a live run has them) against the RerunLogger
    called directly with the same hand-overs."""
    cfg, remote, local = logged_run
    pls = {side: ProcessLogger(cfg, side, str(tmp_path / f"{side}.rrd"), None,
                               f"logproc-{side}", True) for side in ("remote", "local")}
    for side, pl in pls.items():
        pl.ready()
        assert pl._proc.poll() is None
        assert all(_feed(pl, cfg, remote, local, side))
    for side, pl in pls.items():
        pl.flush()
        assert pl._proc.poll() == 0  # reaped: it ended when it had answered
        child, sync = tmp_path / f"{side}.rrd", tmp_path / f"{side}-sync.rrd"
        _sync(cfg, remote, local, side, sync)
        st = pl.stats()
        assert st["samples"] == cfg.steps // cfg.log.every and st["samples_dropped"] == 0
        assert st["batches"] == cfg.steps // BATCH and st["batches_dropped"] == 0
        assert st["events_dropped"] == 0 and st["lost_after_error"] == 0
        assert st["queue_high_water"] >= 1 and pl.report(side) is None
        same_scalars(sync, child)
        arm = "world/true" if side == "remote" else "world/proposed"
        sa, sb = (rrread.read_strips(p, arm) for p in (sync, child))
        assert len(sa) == len(sb) > 0
        for (t1, p1), (t2, p2) in zip(sa, sb, strict=True):
            assert t1 == t2
            np.testing.assert_array_equal(p1, p2)
    ev = rrread.read_text_logs(tmp_path / "local.rrd", "events")
    assert ev == rrread.read_text_logs(tmp_path / "local-sync.rrd", "events")
    assert any("link down" in e[2] for e in ev)


def test_a_lagging_logging_process_never_blocks_the_tick_and_its_drops_are_counted(
        logged_run, tmp_path):
    cfg, remote, local = logged_run
    pl = ProcessLogger(cfg, "remote", str(tmp_path / "lag.rrd"), None, "logproc-lag", True,
                       capacity=4)
    pl.ready()
    os.kill(pl._proc.pid, signal.SIGSTOP)  # a child that takes nothing for a while
    try:
        took, handing = [], 0.0
        # passes of 40 hand-overs (250 kB) until the sender is stuck: the socket's buffer
        # full, the parent's queue full and nothing taken from it in 0.3 s.  (The sender
        # pickles and writes while the tick queues: a pass can end before the socket is
        # full, with a slot free, on a busy host.)
        for _ in range(20):
            t0 = time.perf_counter()
            took += _feed(pl, cfg, remote, local, "remote")
            handing += time.perf_counter() - t0
            if pl._sender._q.full():
                time.sleep(0.3)
                if pl._sender._q.full():
                    break
        t0 = time.perf_counter()
        last = _feed(pl, cfg, remote, local, "remote")  # to a stuck sender: all refused
        handing += time.perf_counter() - t0
        took += last
    finally:
        os.kill(pl._proc.pid, signal.SIGCONT)
    pl.flush()
    n, sent = len(took), sum(took)
    assert 0 < sent < n and not any(last)  # the socket and the queue filled, then refused
    assert handing < 5.0  # hand-overs to a stopped child: none waited for it
    per = BATCH // cfg.log.every
    st = pl.stats()
    assert st["batches"] == n and st["batches_dropped"] == n - sent
    assert st["samples"] == n * per and st["samples_dropped"] == (n - sent) * per
    assert st["dropped_fraction"] == pytest.approx(1 - sent / n)
    assert pl._sender.high_water == 4 and st["queue_capacity"] == 4  # the parent's filled
    assert st["queue_high_water"] >= 4  # the child's, once it read the socket's backlog
    assert pl.report("remote").startswith(
        f"telerecon remote: the Rerun logger fell behind: dropped {(n - sent) * per} of "
        f"{n * per} kept samples")
    # exactly what was sent, in order (passes over the same 40 batches' times)
    rec = rr.RecordingStream("telerecon-test", recording_id="ref")
    rec.save(str(tmp_path / "ref.rrd"))
    ref = RerunLogger(rec, [Case("", {}, cfg)], interval_s=0.1)
    for k, ok in enumerate(took):
        if ok:
            lo = (k % 40) * BATCH
            ref.on_remote_parts(lo, BATCH, _parts(cfg, remote, local, "remote", lo))
    ref.flush()
    rec.flush(timeout_sec=10)
    rec.disconnect()
    same_scalars(tmp_path / "ref.rrd", tmp_path / "lag.rrd")


def test_a_logging_process_that_cannot_open_its_recording_is_one_clear_error(logged_run, tmp_path):
    cfg = logged_run[0]
    pl = ProcessLogger(cfg, "local", str(tmp_path / "no" / "such" / "dir" / "x.rrd"), None,
                       "logproc-bad", True)
    with pytest.raises(LiveError, match="the Rerun logging process failed: .*No such file"):
        pl.ready()
    assert pl._proc.returncode == 2  # it said why and exited; reaped


#: a parent that hands its child 20 batches and dies of SIGKILL without closing anything
#: (its sender thread stopped first, so that all 20 were written)
PARENT = r"""
import functools, json, os, signal, sys
from telerecon.config import load_scenario
from telerecon.logproc import ProcessLogger
from telerecon.remote.pipeline import RemoteChunk, RemotePipeline
cfg = load_scenario("ideal", json.loads(sys.argv[2])).config
remote = RemotePipeline(cfg).step(cfg.steps)
pl = ProcessLogger(cfg, "remote", sys.argv[1], None, "logproc-orphan", True)
pl.ready()
for lo in range(0, 1000, 50):
    assert pl.on_remote_parts(lo, 50, functools.partial(
        RemoteChunk.concat, [remote.slice(slice(lo, lo + 50))]))
assert pl._sender.close(10)  # the sender's stop: it has written all there was when it ends
print(pl._proc.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def _ended(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie has ended
    except FileNotFoundError:
        return True


def test_a_killed_parent_leaves_no_logging_process_and_what_it_sent_is_recorded(logged_run,
                                                                               tmp_path):
    cfg, remote, local = logged_run
    out = tmp_path / "orphan.rrd"
    p = subprocess.run([sys.executable, "-c", PARENT, str(out), json.dumps(LOGGED_SETS)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr
    pid = int(p.stdout.split()[0])
    deadline = time.monotonic() + 30
    while not _ended(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _ended(pid), "the logging process outlived its parent by 30 s"
    _sync(cfg, remote, local, "remote", tmp_path / "ref.rrd", keep=lambda k: k < 20)
    same_scalars(tmp_path / "ref.rrd", out)
    code, line = rrread.verify(out)  # the Rerun SDK's own tool
    assert code == 0, line
