"""Reading a telerecon recording back (``rerun.chunk.RrdReader``).

Used by the tests and by anyone who wants the numbers of a saved run as
arrays.  ``rr.dataframe`` is gone in Rerun 0.41; the chunk reader is the way.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

TIMELINE = "sim_time"


def _norm(entity: str) -> str:
    return entity if entity.startswith("/") else "/" + entity


def read_scalars(path: str | Path, entity: str,
                 timeline: str = TIMELINE) -> tuple[np.ndarray, np.ndarray]:
    """``(t, values)`` of one Scalars entity: t in s (N,), values (N, n), sorted by time."""
    t_parts, v_parts = [], []
    stream = RrdReader(path).stream().filter(content=_norm(entity), has_timeline=timeline,
                                             is_static=False, components="Scalars:scalars")
    for chunk in stream:
        rb = chunk.to_record_batch()
        col = rb.column("Scalars:scalars")
        valid = col.is_valid().to_numpy(zero_copy_only=False)
        if not valid.any():
            continue
        col = col.filter(pa.array(valid))
        width = len(col[0])
        t_parts.append(rb.column(timeline).cast(pa.int64()).to_numpy()[valid] / 1e9)
        v_parts.append(col.flatten().to_numpy().reshape(-1, width))
    if not t_parts:
        raise KeyError(f"no scalars at {entity!r} on timeline {timeline!r} in {path}")
    t = np.concatenate(t_parts)
    v = np.concatenate(v_parts)
    order = np.argsort(t, kind="stable")  # chunks come back in file order
    return t[order], v[order]


def entity_paths(path: str | Path) -> list[str]:
    """Every entity path of the file's recording."""
    return [str(e) for e in RrdReader(path).store().schema().entity_paths()]


def has_blueprint(path: str | Path) -> bool:
    """Whether a blueprint store was saved in the file."""
    return bool(RrdReader(path).blueprints())


def verify(path: str | Path) -> tuple[int, str]:
    """Run ``rerun rrd verify``; ``(exit code, last line)``."""
    cli = Path(sys.executable).with_name("rerun")
    proc = subprocess.run([str(cli), "rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=120)
    return proc.returncode, (proc.stderr.strip().splitlines() or [""])[-1]
