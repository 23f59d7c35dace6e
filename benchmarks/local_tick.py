"""The live local side's tick, timed alone: microseconds a tick, in one process.

    python benchmarks/local_tick.py [--scenario ideal|arm7_hard] [--ticks 3000]

Runs the body of the compiled-wait loop (``local/tickloop.py`` ``Waiter.run``: the wait's
call with one state datagram waiting, its reading and the command sent, ``_take``, the
node's ``_after_command`` with the estimates and receive-log files, ``Ticker.record``) for
each tick, the tick's due time put a microsecond before the call so that it never sleeps.
Prints the 10th, 50th and 99th percentiles and the maximum of a tick's time (the tail: a
tick that runs past 1 ms is a deadline missed), hot (tick after tick) and with the caches
flushed before each tick (a 16 MB write: what a process that sleeps between ticks, on
cores it shares, meets), the first 300 ticks of each left out.

What it is for: old against new in the same minute (a second checkout of the base
commit, e.g. ``git worktree add /tmp/base <commit>``, run alternately with this one); the
figures move with the machine's load (docs/PERFORMANCE.md).  ``ideal`` runs proposed,
no_torque, hgp and twin; ``arm7_hard`` twin and adaptive (issue 28's cases).
"""

from __future__ import annotations

import argparse
import os
import socket
import tempfile
import time

import numpy as np

from telerecon import scenario
from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.local import tickloop as tl
from telerecon.local.node import LocalNode
from telerecon.remote.pipeline import RemotePipeline

METHODS = {"ideal": ["proposed", "no_torque", "hgp", "twin"], "arm7_hard": ["twin", "adaptive"]}
SKIP = 300  # ticks of each pass left out (the references' first blocks, the caches)
#: whether the loop makes Ticker.record at the next call (a checkout before does it here)
DEFERRED = hasattr(tl, "I_REC")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="ideal", choices=sorted(METHODS))
    ap.add_argument("--ticks", type=int, default=3000, help="ticks of each pass")
    args = ap.parse_args()
    N = args.ticks
    cfg = scenario(args.scenario, {"sim.T": 2 * N * 1e-3 + 1,
                                   "local.methods": METHODS[args.scenario]}).config
    ch = RemotePipeline(cfg).step(2 * N + 10)
    dt = cfg.sim.dt
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    snd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    snd.bind(("127.0.0.1", 0))
    tmp = tempfile.mkdtemp()
    node = LocalNode(cfg, ("127.0.0.1", port), snd.getsockname(),
                     estimates=os.path.join(tmp, "est"), rx_log=os.path.join(tmp, "rx"))
    if node._waiter is None:
        raise SystemExit("local_tick: no compiled wait here (not Linux, or libc not found)")
    node.warm_up()
    w, I, F = node._waiter, node._waiter.I, node._waiter.F
    node.epoch = node.online.epoch = epoch = rt.clock()
    ticker = rt.Ticker(dt, epoch)
    node.ticks = ticker.stats
    F[tl.F_EPOCH] = epoch
    if hasattr(w, "_start_feed"):  # (a checkout before the loop fed the states)
        w._start_feed()
    I[tl.I_STEPS], I[tl.I_PHASE] = 2 * N + 10, tl.PH_WAIT
    sh = rt.monotonic_shift_ns
    inbox: list = []

    fast = getattr(w, "_fast", False)  # (a checkout before stepped every tick in Python)
    if fast:  # as run() sets it up
        I[tl.I_FAST], I[tl.I_HAVE] = 1, int(node.online._new is not None)
        I[tl.I_EST_N] = node.estimates.n

    def tick(k: int) -> None:  # Waiter.run's body, as it runs it
        I[tl.I_K] = k
        if fast:  # back after this tick (the loop would sleep to the next), synced as often
            I[tl.I_BACK_K] = k + 1  # as the loop syncs (every w.back ticks)
        while True:
            I[tl.I_SHIFT], F[tl.F_SHIFT_NEXT] = sh.value, sh.next
            why = w._call()
            if fast and why == tl.R_TREF:
                node.online._refill()
                continue
            if fast and why == getattr(tl, "R_ADAPT", None):
                w._adapt_rest()
                continue
            if fast and why == tl.R_FAST:
                if I[tl.I_FAST_N] >= w.back or I[tl.I_EST_N] == len(node.estimates.buf):
                    w._fast_sync()
                return
            if why == tl.R_TICK:
                break
            if why == tl.R_REF:
                node._cmd_ref.at(int(I[tl.I_CMD_I]))
                I[tl.I_REF_K0], w.cq, w.cqd = node._cmd_ref._blocks[None]
            elif why == tl.R_SHIFT:
                sh()
            elif why == tl.R_FULL:
                w._take(inbox)
        w._take(inbox)
        m = int(I[tl.I_M])
        node.commands_sent += 1
        node._q_ref = w.cq[int(I[tl.I_CMD_I] - I[tl.I_REF_K0])]
        node._after_command(k, m, inbox)
        inbox.clear()
        if DEFERRED:  # the record made at the next call's start
            I[tl.I_REC], I[tl.I_REC_K], I[tl.I_REC_M] = 1, k, m
        else:
            ticker.record(k, float(F[tl.F_LATE]), m)

    junk = np.zeros(2 << 20)
    out = []
    for cold, ticks in ((False, range(N)), (True, range(N, 2 * N))):
        took = []
        for k in ticks:
            j = max(k - 3, 0)  # a sample 3 ticks old, as on a 3 ms link
            t = epoch + j * dt
            snd.sendto(wire.state(0xABCD, j, t + 1e-4, t, 0.0, 0.0, -1, ch.q_m[j], ch.qd_m[j],
                                  ch.eta_hat[j], ch.tau_hat[j]), ("127.0.0.1", port))
            if cold:
                junk += 1.0
            F[tl.F_EPOCH] = rt.clock() - k * dt - 1e-6  # tick k due a microsecond ago
            t0 = time.perf_counter()
            tick(k)
            took.append(time.perf_counter() - t0)
        us = np.array(took[SKIP:]) * 1e6
        out.append(f"{'cold' if cold else 'hot'} p10/p50/p99/max {np.percentile(us, 10):.1f}/"
                   f"{np.median(us):.1f}/{np.percentile(us, 99):.1f}/{us.max():.1f} us")
    if hasattr(w, "sync"):  # what the loop fed, counted (Waiter.run does it at its end)
        w.sync()
    node.close()
    snd.close()
    print(f"local_tick {args.scenario}: " + ", ".join(out) +
          f" ({node.online.stats.packets} states taken)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
