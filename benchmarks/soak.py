"""Long headless runs: time linear in T, memory independent of T.

Runs ``telerecon run ideal --headless`` (the command line keeps only the
metrics and streams the run in chunks) for several horizons, each in its own
process so each peak RSS is its own, and prints per horizon the wall time per
simulated second and the peak RSS, as ratios against the shortest run of the
same session.  ``--day`` adds one simulated day (T = 86400 s, 86.4 M steps,
about ten minutes here).  The streamed metrics are checked against an
in-memory run chunked the same way for the shortest horizon.

    python benchmarks/soak.py [--T 100 400 1600] [--day]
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
    args = ap.parse_args()
    horizons = sorted(args.T) + ([86400.0] if args.day else [])
    run(5.0)  # warm-up: numba's disk cache and the page cache
    rows = []
    for T in horizons:
        t0 = time.perf_counter()
        metrics, cost = run(T)
        rows.append((T, metrics, cost, time.perf_counter() - t0))
        print(f"T = {T:>8g} s: {cost['wall_s']:8.1f} s run, {cost['wall_s'] / T * 1e3:6.2f} ms "
              f"per simulated s, peak RSS {cost['rss_kb'] / 1024:6.0f} MB", flush=True)
    T0, _, c0, _ = rows[0]
    for T, _, c, _ in rows[1:]:
        print(f"T = {T:g} s against T = {T0:g} s: wall time per simulated second x "
              f"{(c['wall_s'] / T) / (c0['wall_s'] / T0):.2f} (1 = linear in T), peak RSS x "
              f"{c['rss_kb'] / c0['rss_kb']:.2f} (1 = independent of T)")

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
