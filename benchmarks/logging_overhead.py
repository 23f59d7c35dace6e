"""Logging overhead: the 100 s ``ideal`` scenario with all methods, with --save vs without.

Both runs happen in this process, alternated, after a warm-up run that pays
numba's compile/cache load; the best of ``--repeat`` is compared.  Prints the
ratio (goal <= 1.3) and the recording's size (goal <= 50 MB).

    python benchmarks/logging_overhead.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from telerecon import api
from telerecon.config import load_scenario
from telerecon.engine import run_cases, scenario_cases


def run_plain(cases) -> float:
    t0 = time.perf_counter()
    run_cases(cases)
    return time.perf_counter() - t0


def run_logged(scenario, path: Path) -> float:
    t0 = time.perf_counter()
    api.run(scenario, viewer=api.Viewer(save=str(path)))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    scenario = load_scenario("ideal")
    cases = scenario_cases(scenario)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ideal.rrd"
        run_plain(cases)  # warm-up: numba cache load, MuJoCo model compile
        plain, logged = [], []
        for _ in range(args.repeat):
            plain.append(run_plain(cases))
            logged.append(run_logged(scenario, path))
        size = path.stat().st_size / 1e6
    ratio = min(logged) / min(plain)
    print(f"{'ideal, 100 s, 3 methods':<28} {'seconds':>8}")
    print(f"{'  no logging':<28} {min(plain):8.3f}")
    print(f"{'  --save (rrd)':<28} {min(logged):8.3f}")
    print(f"logging overhead ratio {ratio:.3f}  (goal <= 1.3)  {'OK' if ratio <= 1.3 else 'MISS'}")
    print(f"recording size {size:.1f} MB  (goal <= 50 MB)  {'OK' if size <= 50 else 'MISS'}")


if __name__ == "__main__":
    main()
