"""Record or check every preset's metrics, bit for bit.

    python benchmarks/same_numbers.py --record benchmarks/same_numbers_ref.json   # before a change
    python benchmarks/same_numbers.py --check benchmarks/same_numbers_ref.json    # after it

Runs ``telerecon run PRESET --headless --json`` for every bundled preset and
``telerecon sweep delay_sweep`` through the installed console script (so it
works across layouts), and compares the metrics and the sweep rows exactly:
JSON floats round-trip, so equal text means equal bits.  A refactor that
claims "no number changes" proves it with ``--check``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

EXE = str(Path(sys.executable).with_name("telerecon"))
#: what may differ between two runs of the same config: wall-clock time, and the echoed
#: config of each case (a new config field with its default is no number that changed;
#: every case's label and overrides are still compared)
VOLATILE = ("elapsed_s", "config")


def _run(*args: str) -> str:
    p = subprocess.run([EXE, *args], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"same_numbers: telerecon {' '.join(args)} failed: {p.stderr.strip()[-500:]}")
    return p.stdout


def _presets() -> list[str]:
    return [line.split()[0] for line in _run("list").splitlines() if line.strip()]


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _sweep() -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "s.parquet"
        csv = Path(tmp) / "s.csv"
        _run("sweep", "delay_sweep", "--out", str(out), "--csv", str(csv), "--workers", "1")
        import csv as csvmod

        with open(csv, newline="") as f:
            rows = [_strip(dict(r)) for r in csvmod.DictReader(f)]
    return sorted(rows, key=lambda r: json.dumps(r, sort_keys=True))


def collect() -> dict:
    runs = {}
    for name in _presets():
        if name == "delay_sweep":
            continue
        out = json.loads(_run("run", name, "--headless", "--json"))
        runs[name] = _strip({k: out[k] for k in ("metrics", "cases") if k in out})
        print(f"same_numbers: {name}", file=sys.stderr, flush=True)
    return {"runs": runs, "sweep_delay_sweep": _sweep()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", metavar="FILE.json")
    g.add_argument("--check", metavar="FILE.json")
    args = ap.parse_args()
    now = collect()
    if args.record:
        Path(args.record).write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"same_numbers: recorded {len(now['runs'])} presets and "
              f"{len(now['sweep_delay_sweep'])} sweep rows in {args.record}")
        return 0
    ref = _strip(json.loads(Path(args.check).read_text()))  # recorded with VOLATILE kept
    bad = [name for name in sorted(set(ref["runs"]) | set(now["runs"]))
           if ref["runs"].get(name) != now["runs"].get(name)]
    if ref["sweep_delay_sweep"] != now["sweep_delay_sweep"]:
        bad.append("sweep delay_sweep")
    if bad:
        print(f"same_numbers: DIFFERENT: {', '.join(bad)}")
        return 1
    print(f"same_numbers: identical, bit for bit: {len(now['runs'])} presets and "
          f"{len(now['sweep_delay_sweep'])} sweep rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
