"""What logging to Rerun costs a live node's tick (issue 28, item 2), in one process.

    python benchmarks/live_logging.py [--seconds 10] [--side local] [--out FILE.json]

A 1 kHz tick loop (``telerecon.channel.realtime.Ticker``, the loop the nodes run)
hands a logger one 50-tick chunk of a real ``ideal`` run (proposed, no_torque, hgp,
twin) every 50 ticks, as ``local/node.py`` and ``remote/live.py`` do, and nothing
else: the tick does no other work, so what it loses is the logging's.  Four loops
in a row, each ``--seconds`` long, in the same process and minute:

* ``none``: no logger (what the machine allows a bare loop);
* ``sync``: the RerunLogger called on the tick thread (the path before the logging
  thread: its send, about once a second, lands in a tick);
* ``thread``: the same logger behind :class:`telerecon.logthread.QueuedLogger`;
* ``process``: :class:`telerecon.logproc.ProcessLogger`, what a live node runs: the
  chunk's parts pickled to a logging process (the same logger and thread, in it).

Each loop saves its own .rrd (in a temporary folder).  Printed per loop: ticks,
deadline misses, lateness p50/p99/max, how long a logger call held the tick (p99,
max; and the tick thread's own CPU in it, p99), and what the logging thread
dropped; with the machine's load average.  The process's own CPU is not the tick's: it
is not in these figures.  This is a measurement: it exits 0
whatever the figures.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import time
from pathlib import Path

import rerun as rr

from telerecon.channel import realtime as rt
from telerecon.config import load_scenario
from telerecon.engine import Case, observe
from telerecon.local.node import _logged
from telerecon.logproc import ProcessLogger
from telerecon.logthread import off_the_tick
from telerecon.remote.pipeline import RemoteChunk, RemotePipeline
from telerecon.rrlog import RerunLogger

BATCH = 50
FOUR = ["proposed", "no_torque", "hgp", "twin"]


def loop(kind: str, cfg, remote, local, side: str, seconds: float, folder: Path) -> dict:
    logger = rec = None
    if kind == "process":
        logger = ProcessLogger(cfg, side, str(folder / f"{kind}.rrd"), None, "bench-process",
                               False)
        logger.ready()
    elif kind != "none":
        rec = rr.RecordingStream("telerecon-bench", recording_id=f"bench-{kind}")
        rec.save(str(folder / f"{kind}.rrd"))
        logger = RerunLogger(rec, [Case("", {}, cfg)], interval_s=0.1)
        if kind == "thread":
            logger = off_the_tick(logger)
        # what a node's warm-up does: the kinematics compiled before tick 0
        logger.logs[0].kin.points(remote.q[:2])
        if side == "remote":
            logger.logs[0].plant.mass_matrix_batch(remote.q[:2])
    rt.quiet_gc()
    steps = round(seconds / cfg.sim.dt)
    ticker = rt.Ticker(cfg.sim.dt, rt.clock() + 0.05)
    held, cpu = rt.Histogram(), rt.Histogram()
    k = 0
    while k < steps:
        late = ticker.wait(k)
        m = min(max(ticker.due() - k + 1, 1), steps - k)
        for j in range(k, k + m):
            if logger is not None and (j + 1) % BATCH == 0:
                lo = (j + 1 - BATCH) % (cfg.steps - BATCH)
                sl = slice(lo, lo + BATCH)
                t0, c0 = time.perf_counter(), time.thread_time()
                if kind == "process" and side == "remote":
                    logger.on_remote_parts(lo, BATCH, functools.partial(
                        RemoteChunk.concat, [remote.slice(sl)]))
                elif kind == "process":
                    logger.on_local_parts(lo, BATCH, functools.partial(
                        _logged, [(local.slice(sl), remote.t[sl], None)], remote.q.shape[1],
                        tuple(FOUR), False))
                elif side == "remote":
                    logger.on_remote(lo, remote.slice(sl))
                else:
                    logger.on_local(remote.t[sl], local.slice(sl))
                held.add(time.perf_counter() - t0)
                cpu.add(time.thread_time() - c0)
        ticker.record(k, late, m)
        k += m
    out = {"loop": kind, **ticker.stats.to_dict(),
           "logger_call_p99_ms": held.summary_ms()["p99_ms"],
           "logger_call_max_ms": held.summary_ms()["max_ms"],
           "logger_call_cpu_p99_ms": cpu.summary_ms()["p99_ms"]}
    if logger is not None:
        logger.flush()
        if rec is not None:
            rec.flush(timeout_sec=10)
            rec.disconnect()
        if hasattr(logger, "stats"):
            out["logging"] = logger.stats()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--side", choices=["local", "remote"], default="local")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    cfg = load_scenario("ideal", {"sim.T": 20.0, "sim.gravity": 0.0, "channel.delay": 1.0,
                                  "local.methods": FOUR}).config
    remote = RemotePipeline(cfg).step(cfg.steps)
    local = observe(cfg, remote)
    rows = []
    with tempfile.TemporaryDirectory(prefix="telerecon-bench-") as d:
        for kind in ("none", "sync", "thread", "process"):
            load = open("/proc/loadavg").read().split()[:3]
            r = loop(kind, cfg, remote, local, args.side, args.seconds, Path(d))
            r["loadavg"] = load
            rows.append(r)
            late = (f"lateness p50 {r['lateness_p50_ms']} / p99 {r['lateness_p99_ms']} / max "
                    f"{r['lateness_max_ms']} ms")
            drop = r.get("logging", {}).get("samples_dropped", "-")
            print(f"{kind:<7} {r['ticks']} ticks, {r['deadline_misses']} misses "
                  f"({100 * r['deadline_misses'] / r['ticks']:.2f} %), {late}; logger call "
                  f"p99 {r['logger_call_p99_ms']} / max {r['logger_call_max_ms']} ms (its CPU p99 "
                  f"{r['logger_call_cpu_p99_ms']} ms); "
                  f"dropped {drop}; load {' '.join(load)}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
