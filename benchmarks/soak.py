"""Long headless runs: time linear in T, memory independent of T.

Runs ``telerecon run ideal --headless`` (the command line keeps only the
metrics and streams the run in chunks) for several horizons, each in its own
process so each peak RSS is its own, and prints per horizon the wall time and
the peak RSS; then the cost per simulated second from a straight-line fit and
how far the runs sit from it, and each peak RSS as a ratio against the
shortest run of the same session.  ``--day`` adds one simulated day (T = 86400 s, 86.4 M steps,
about ten minutes here).  The streamed metrics are checked against an
in-memory run chunked the same way for the shortest horizon.

    python benchmarks/soak.py [--T 100 400 1600] [--day] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

_CHILD = r"""
import json, re, sys, time
from telerecon.cli import main
t0 = time.perf_counter()
code = main(["run", "ideal", "--headless", "--json", "--set", f"sim.T={sys.argv[1]}"])
# VmHWM: this program's own peak (ru_maxrss would count the parent's pages before exec)
hwm = int(re.search(r"VmHWM:\s+(\d+) kB", open("/proc/self/status").read()).group(1))
print(json.dumps({"code": code, "wall_s": time.perf_counter() - t0, "rss_kb": hwm}),
      file=sys.stderr)
"""


def run(T: float) -> tuple[dict, dict]:
    """One headless run of ``ideal`` at horizon T: (its --json output, wall time and RSS)."""
    out = subprocess.run([sys.executable, "-c", _CHILD, repr(T)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout), json.loads(out.stderr.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, nargs="+", default=[100.0, 400.0, 1600.0])
    ap.add_argument("--day", action="store_true", help="add T = 86400 s (one simulated day)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs per horizon "
                    "(the day runs once)")
    args = ap.parse_args()
    horizons = sorted(args.T) + ([86400.0] if args.day else [])
    run(5.0)  # warm-up: numba's disk cache and the page cache
    rows = []
    for T in horizons:
        t0 = time.perf_counter()
        tries = [run(T) for _ in range(1 if T >= 86400 else args.repeat)]
        metrics, cost = min(tries, key=lambda r: r[1]["wall_s"])
        # the same numbers every time (elapsed_s aside)
        assert all(m["metrics"] == metrics["metrics"] for m, _ in tries)
        rows.append((T, metrics, cost, time.perf_counter() - t0))
        print(f"T = {T:>8g} s: {cost['wall_s']:8.1f} s run, {cost['wall_s'] / T * 1e3:6.2f} ms "
              f"per simulated s, peak RSS {cost['rss_kb'] / 1024:6.0f} MB", flush=True)
    # time: a least-squares line t = a + b T (a: start-up, b: cost per simulated second);
    # linear when every run sits on it
    Ts = [r[0] for r in rows]
    ts = [r[2]["wall_s"] for r in rows]
    mT, mt = sum(Ts) / len(Ts), sum(ts) / len(ts)
    b = (sum((T - mT) * (t - mt) for T, t in zip(Ts, ts, strict=True))
         / sum((T - mT) ** 2 for T in Ts))
    a = mt - b * mT
    dev = max(abs(t - (a + b * T)) / t for T, t in zip(Ts, ts, strict=True))
    print(f"time: {b * 1e3:.2f} ms per simulated second after a {a:.2f} s start; the largest "
          f"run's distance from that line is {dev:.1%} of its time (0 = linear in T)")
    T0, _, c0, _ = rows[0]
    for T, _, c, _ in rows[1:]:
        print(f"peak RSS at T = {T:g} s / at T = {T0:g} s: x {c['rss_kb'] / c0['rss_kb']:.2f} "
              "(1 = independent of T)")

    # the streamed metrics are those of an in-memory run (any chunking: bit for bit)
    from telerecon import api

    kept = api.run("ideal", {"sim.T": T0})[0].metrics
    streamed = rows[0][1]["metrics"]
    same = all(kept[m]["ise_q"] == streamed[m]["ise_q"]
               and kept[m]["diverged_at"] == streamed[m]["diverged_at"]
               for m in ("proposed", "no_torque", "hgp"))
    print(f"streamed metrics at T = {T0:g} s equal an in-memory run's: {same}")
    print(f"(this process: peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}"
          " MB after the in-memory run)")


if __name__ == "__main__":
    main()
