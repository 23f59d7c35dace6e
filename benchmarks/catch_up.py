"""A live local side's catch-up: m late ticks as one chunk, or tick by tick.

    python benchmarks/catch_up.py [--scenario ideal|arm7_hard] [--seconds 6]

A live local side that wakes up m ticks late steps those m ticks at once
(``LocalNode._after_command``): up to ``CATCH_UP_BY_TICKS`` of them tick by tick
(``OnlineLocal.step_one``), more as one chunk (``OnlineLocal.step``).  Both give the
same numbers bit for bit; what differs is the cost.  This steps one local side through
a run, fed a sample a tick three ticks old, in turn one tick, then m ticks as a chunk,
for each m, and prints each chunk's median time against m one-tick steps' (the one-tick
median of the same run times m): a ratio above 1 is a chunk that costs more than
stepping its ticks one by one.  ``CATCH_UP_BY_TICKS`` stays below the m where that
stops holding in either scenario (issue 28's cases).  The figures move with the
machine's load; the ratio, made of times taken in the same minutes, less.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from telerecon import scenario
from telerecon.channel import wire
from telerecon.local.node import CATCH_UP_BY_TICKS
from telerecon.local.online import OnlineLocal
from telerecon.remote.pipeline import RemotePipeline

METHODS = {"ideal": ["proposed", "no_torque", "hgp", "twin"], "arm7_hard": ["twin", "adaptive"]}
SIZES = (2, 3, 4, 5, 6, 8, 12)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="arm7_hard", choices=sorted(METHODS))
    ap.add_argument("--seconds", type=float, default=6.0, help="simulated time stepped")
    args = ap.parse_args()
    cfg = scenario(args.scenario, {"sim.T": args.seconds + 0.5, "channel.delay": 0.05,
                                   "local.methods": METHODS[args.scenario]}).config
    dt, steps = cfg.sim.dt, int(args.seconds / cfg.sim.dt)
    c = RemotePipeline(cfg).step(steps + 10)
    on = OnlineLocal(cfg, exact=True)

    def feed(k: int) -> None:  # the sample taken 3 ticks before tick k
        j = max(k - 3, 0)
        on.feed(wire.state(7, j, j * dt, j * dt, 0.0, 0.0, -1, c.q_m[j], c.qd_m[j],
                           c.eta_hat[j], c.tau_hat[j]))

    took: dict[int, list[float]] = {m: [] for m in (1, *SIZES)}
    k = 0
    while k < 300:  # the compiled paths loaded, the reference blocks made
        feed(k)
        on.step_one(k * dt)
        k += 1
    order = [m for s in SIZES for m in (1, s)]
    while True:
        for m in order:
            if k + m > steps:
                break
            for j in range(k, k + m):
                feed(j)
            t0 = time.perf_counter()
            if m == 1:
                on.step_one(k * dt)
            else:
                on.step((k + np.arange(m)) * dt)
            took[m].append(time.perf_counter() - t0)
            k += m
        else:
            continue
        break
    one = float(np.median(took[1])) * 1e6
    print(f"catch_up {args.scenario}: one tick {one:.1f} us (median of {len(took[1])}); "
          f"CATCH_UP_BY_TICKS = {CATCH_UP_BY_TICKS}")
    for m in SIZES:
        chunk = float(np.median(took[m])) * 1e6
        print(f"  m = {m:2d}: chunk {chunk:7.1f} us, {m} one-tick steps {m * one:7.1f} us, "
              f"chunk / ticks {chunk / (m * one):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
