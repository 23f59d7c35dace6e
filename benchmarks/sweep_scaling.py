"""Parallel efficiency of `telerecon sweep`: the 32-case delay_sweep on 1 and 2 local workers.

Each sweep runs as a user runs it, as a fresh `telerecon sweep` process into a
fresh results directory.  Prints the time of the sweep phase (as the command
reports it: workers start, tasks run, parts are written), the cases per second,
the speed-up (goal >= 1.8 on 2 workers), and the same for the whole command,
process start-up and imports included.

    python benchmarks/sweep_scaling.py [--workers 1,2] [--set sim.T=100]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(workers: int, sets: list[str], out: Path) -> tuple[float, float]:
    """(wall time of the command, time of its sweep phase as the command reports it)."""
    cmd = [sys.executable, "-m", "telerecon", "sweep", "delay_sweep", "--workers", str(workers),
           "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    phase = float(re.search(r"in ([0-9.]+) s$", p.stderr.strip().splitlines()[-1]).group(1))
    return wall, phase


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    cases = 32
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        run(1, [*args.sets, "sim.T=5"], Path(tmp) / "warm")  # numba cache, page cache
        for w in counts:
            times[w] = run(w, args.sets, Path(tmp) / f"w{w}")
    b_wall, b_phase = times[counts[0]]
    print(f"{'workers':>7} {'command s':>10} {'sweep s':>8} {'cases/s':>8} {'speed-up':>9} "
          f"{'(command)':>10}")
    for w in counts:
        wall, phase = times[w]
        print(f"{w:>7} {wall:10.2f} {phase:8.2f} {cases / phase:8.2f} {b_phase / phase:9.2f} "
              f"{b_wall / wall:10.2f}")
    if 2 in times and 1 in times:
        s = times[1][1] / times[2][1]
        print(f"speed-up of the sweep on 2 workers {s:.2f} (goal >= 1.8) "
              f"{'OK' if s >= 1.8 else 'MISS'}; the whole command, start-up included, "
              f"{times[1][0] / times[2][0]:.2f}")


if __name__ == "__main__":
    main()
