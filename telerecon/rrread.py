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


def _scalar_chunks(stream, timeline: str) -> dict[str, tuple[list, list]]:
    parts: dict[str, tuple[list, list]] = {}
    for chunk in stream:
        rb = chunk.to_record_batch()
        col = rb.column("Scalars:scalars")
        valid = col.is_valid().to_numpy(zero_copy_only=False)
        if not valid.any():
            continue
        col = col.filter(pa.array(valid))
        width = len(col[0])
        ts, vs = parts.setdefault(str(chunk.entity_path), ([], []))
        ts.append(rb.column(timeline).cast(pa.int64()).to_numpy()[valid] / 1e9)
        vs.append(col.flatten().to_numpy().reshape(-1, width))
    return parts


def _sorted(ts: list, vs: list) -> tuple[np.ndarray, np.ndarray]:
    t = np.concatenate(ts)
    v = np.concatenate(vs)
    order = np.argsort(t, kind="stable")  # chunks come back in file order
    return t[order], v[order]


def read_scalars(path: str | Path, entity: str,
                 timeline: str = TIMELINE) -> tuple[np.ndarray, np.ndarray]:
    """``(t, values)`` of one Scalars entity: t in s (N,), values (N, n), sorted by time."""
    stream = RrdReader(path).stream().filter(content=_norm(entity), has_timeline=timeline,
                                             is_static=False, components="Scalars:scalars")
    parts = _scalar_chunks(stream, timeline)
    if _norm(entity) not in parts:
        raise KeyError(f"no scalars at {entity!r} on timeline {timeline!r} in {path}")
    return _sorted(*parts[_norm(entity)])


def read_all_scalars(path: str | Path,
                     timeline: str = TIMELINE) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every Scalars entity of the file in one pass: ``{path: (t, values)}``."""
    stream = RrdReader(path).stream().filter(has_timeline=timeline, is_static=False,
                                             components="Scalars:scalars")
    return {e: _sorted(*p) for e, p in _scalar_chunks(stream, timeline).items()}


def read_strips(path: str | Path, entity: str,
                timeline: str = TIMELINE) -> list[tuple[float, np.ndarray]]:
    """``[(t, points (k, 3)), ...]`` of a LineStrips3D entity with one strip per time, sorted."""
    out = []
    stream = RrdReader(path).stream().filter(content=_norm(entity), has_timeline=timeline,
                                             is_static=False,
                                             components="LineStrips3D:strips")
    for chunk in stream:
        rb = chunk.to_record_batch()
        t = rb.column(timeline).cast(pa.int64()).to_numpy() / 1e9
        for ti, strips in zip(t, rb.column("LineStrips3D:strips").to_pylist(), strict=True):
            if strips:
                out.append((float(ti), np.asarray(strips[0], dtype=float)))
    return sorted(out, key=lambda row: row[0])


def read_text_logs(path: str | Path, entity: str,
                   timeline: str = TIMELINE) -> list[tuple[float, str | None, str]]:
    """``[(t, level, text), ...]`` of a TextLog entity, sorted by time."""
    out = []
    for chunk in RrdReader(path).stream().filter(content=_norm(entity), has_timeline=timeline,
                                                 is_static=False):
        rb = chunk.to_record_batch()
        if "TextLog:text" not in rb.schema.names:
            continue
        t = rb.column(timeline).cast(pa.int64()).to_numpy() / 1e9
        texts = rb.column("TextLog:text").to_pylist()
        levels = (rb.column("TextLog:level").to_pylist() if "TextLog:level" in rb.schema.names
                  else [None] * len(t))
        for ti, tx, lv in zip(t, texts, levels, strict=True):
            if tx:
                out.append((float(ti), lv[0] if lv else None, tx[0]))
    return sorted(out, key=lambda row: row[0])


def _active_blueprint(reader: RrdReader) -> list:
    """The file's blueprint store the viewer shows, the last one sent (none or one).

    A run sends its blueprint when it starts and again at its end with the
    legends placed (rrlog.RerunLogger.final_blueprint).  A chunk's id is a TUID,
    which starts with the time it was made.
    """
    bps = reader.blueprints()
    return sorted(bps, key=lambda bp: min(str(c.id) for c in reader.stream(store=bp)))[-1:]


def blueprint_views(path: str | Path) -> list[tuple[str, str, str | None]]:
    """``(view class, origin, name)`` of every view in the file's active blueprint."""
    reader = RrdReader(path)
    views = []
    for bp in _active_blueprint(reader):
        for chunk in reader.stream(store=bp).filter(content="/view/**"):
            rb = chunk.to_record_batch()
            names = rb.schema.names
            if "ViewBlueprint:class_identifier" not in names:
                continue
            for i in range(rb.num_rows):
                cls = rb.column("ViewBlueprint:class_identifier")[i].as_py()
                if not cls:
                    continue
                origin = rb.column("ViewBlueprint:space_origin")[i].as_py()
                name = (rb.column("ViewBlueprint:display_name")[i].as_py()
                        if "ViewBlueprint:display_name" in names else None)
                views.append((cls[0], origin[0] if origin else "", name[0] if name else None))
    return views


def _view_property(path: str | Path, component: str) -> dict[str, object]:
    """Per view of the file's active blueprint, by name, the value of one of its
    properties' components (``"PlotLegend:corner"``, ...); views without it left out."""
    reader = RrdReader(path)
    names: dict[str, str] = {}
    values: dict[str, object] = {}
    for chunk in (c for bp in _active_blueprint(reader)
                  for c in reader.stream(store=bp).filter(content="/view/**")):
        rb = chunk.to_record_batch()
        entity = str(chunk.entity_path)
        if "ViewBlueprint:display_name" in rb.schema.names:
            for v in rb.column("ViewBlueprint:display_name").to_pylist():
                if v:
                    names[entity] = v[0]
        if component in rb.schema.names:
            for v in rb.column(component).to_pylist():
                if v:
                    values[entity.rsplit("/", 1)[0]] = v[0]  # /view/<id>/<property>
    return {names[view]: v for view, v in values.items() if view in names}


def legend_corners(path: str | Path) -> dict[str, str]:
    """Per time-series view of the file's active blueprint, by name, the corner its
    legend is in: ``"LeftTop"``, ``"RightTop"``, ``"LeftBottom"`` or ``"RightBottom"``
    (views that leave it to the viewer are left out)."""
    import rerun.blueprint as rrb

    return {name: rrb.Corner2D(c).name
            for name, c in _view_property(path, "PlotLegend:corner").items()}


def time_axes(path: str | Path) -> dict[str, tuple[float, float]]:
    """Per time-series view of the file's active blueprint that sets one, by name, its
    time axis' range ``(start, end)`` (s)."""
    return {name: (r["start"] / 1e9, r["end"] / 1e9)
            for name, r in _view_property(path, "TimeAxis:view_range").items()}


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
