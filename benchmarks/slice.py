"""What the tick threads' short scheduler slice buys (channel/realtime.py ``short_slice``).

    python benchmarks/slice.py [--seconds 10] [--pairs 2] [--out FILE.json]

Three bare 1 kHz tick loops (``telerecon.channel.realtime.Ticker`` with no work, the loop
the nodes run), concurrently, from one epoch: with the kernel's default slice, then each
loop asking for the short one, alternated ``--pairs`` times; alone, then beside two busy
processes (a pure-Python spin each: what a laptop compiling beside a live run gives the
scheduler).  Printed per run: each loop's deadline misses (% of its ticks) and the slice
it ran on (read back from the kernel), with the load average.  A measurement: it exits 0
whatever the figures (docs/PERFORMANCE.md: this machine's speed moves within minutes,
hence the alternation).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

LOOP = r"""
import json, sys
from telerecon.channel import realtime as rt
T, epoch, short = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == "short"
rt.precise_timers()
slice_us = rt.short_slice() if short else (rt.sched_attr() or [0] * 6)[5] / 1000.0
rt.quiet_gc()
ticker = rt.Ticker(1e-3, epoch)
steps, k = round(T / 1e-3), 0
while k < steps:
    late = ticker.wait(k)
    m = min(max(ticker.due() - k + 1, 1), steps - k)
    ticker.record(k, late, m)
    k += m
print(json.dumps({**ticker.stats.to_dict(), "slice_us": slice_us}))
"""

SPIN = ("import time, sys\nend = time.monotonic() + float(sys.argv[1])\n"
        "while time.monotonic() < end:\n    sum(range(10000))\n")


def run(seconds: float, short: bool, busy: int) -> dict:
    epoch = time.monotonic() + 1.0  # past every interpreter's start-up
    hogs = [subprocess.Popen([sys.executable, "-c", SPIN, repr(seconds + 1.5)])
            for _ in range(busy)]
    loops = [subprocess.Popen([sys.executable, "-c", LOOP, repr(seconds), repr(epoch),
                               "short" if short else "default"], stdout=subprocess.PIPE,
                              text=True) for _ in range(3)]
    out = [json.loads(p.communicate(timeout=seconds + 60)[0]) for p in loops]
    for h in hogs:
        h.wait(timeout=seconds + 60)
    return {"busy": busy, "slice": "short" if short else "default",
            "misses": [s["deadline_misses"] / s["ticks"] for s in out],
            "slice_us": [s["slice_us"] for s in out],
            "loadavg": open("/proc/loadavg").read().split()[:3]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    rows = []
    for busy in (0, 2):
        for _ in range(args.pairs):
            for short in (False, True):
                r = run(args.seconds, short, busy)
                rows.append(r)
                print(f"{busy} busy, {r['slice']:<7} slice ({r['slice_us'][0]} us): misses "
                      + " ".join(f"{100 * x:.2f}%" for x in r["misses"])
                      + f"; load {' '.join(r['loadavg'])}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
