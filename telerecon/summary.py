"""Summaries of sweep results: a table per method and setting, a plot, a Rerun recording.

``telerecon summarize RESULTS --by KEY[,KEY...] [--plot F.png] [--save F.rrd]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from telerecon.config import ConfigError
from telerecon.files import atomic_path
from telerecon.sweeps import METRIC_COLUMNS, SMDO_COLUMNS

#: bootstrap resamples for the 95 % interval of the mean over a group's cases (seeds)
BOOTSTRAP_RESAMPLES = 9999
#: the bootstrap's seed: the same results give the same interval, bit for bit
BOOTSTRAP_SEED = 0


def mean_interval(values: list[float], confidence: float = 0.95) -> tuple[float, float] | None:
    """A bootstrap interval (BCa, seeded) for the mean of ``values``; None below two values.

    ``scipy.stats.bootstrap`` with :data:`BOOTSTRAP_RESAMPLES` resamples and a
    generator seeded with :data:`BOOTSTRAP_SEED` afresh for each call, so a
    group's interval depends on its own values only.  Values that are all equal
    have the interval ``(v, v)`` (BCa's acceleration is undefined there).
    """
    if len(values) < 2:
        return None
    x = np.asarray(values, dtype=np.float64)
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    from scipy.stats import bootstrap

    res = bootstrap((x,), np.mean, confidence_level=confidence,
                    n_resamples=BOOTSTRAP_RESAMPLES, method="BCa",
                    rng=np.random.default_rng(BOOTSTRAP_SEED))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (np.isfinite(lo) and np.isfinite(hi)):  # BCa degenerate: the plain percentiles
        res = bootstrap((x,), np.mean, confidence_level=confidence,
                        n_resamples=BOOTSTRAP_RESAMPLES, method="percentile",
                        rng=np.random.default_rng(BOOTSTRAP_SEED))
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return lo, hi


def summarize(table, by: str | list[str] | None = None) -> tuple[list[str], list[dict]]:
    """Mean (with a 95 % interval) / median / worst ISE per method per value of the ``by`` key(s).

    ``by`` is one dotted key or several (``channel.delay,sim.gravity``); the
    first is the x axis of the plot, the others split the series.  The groups
    are pyarrow's (``Table.group_by(...).aggregate``); the ISE statistics are
    over the cases that converged, the interval a seeded bootstrap over them
    (:func:`mean_interval`; None with fewer than two).
    Returns ``(keys, rows)``.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    names = table.column_names
    fixed = {"seed", "method", "case", "case_id", "elapsed_s", "status", "error",
             *METRIC_COLUMNS, *SMDO_COLUMNS}
    swept = [n for n in names if n not in fixed]
    if by is None:
        if not swept:
            raise ConfigError("the results sweep no key; nothing to summarize by")
        keys = swept[:1]
    else:
        keys = [k.strip() for k in by.split(",")] if isinstance(by, str) else list(by)
    for k in keys:
        if k not in names:
            raise ConfigError(f"--by {k}: not a column of the results "
                              f"(swept: {', '.join(swept) or 'none'})")
    status = table.column("status")
    ok = pc.equal(status, "ok")
    cols = {f"k{i}": table.column(k) for i, k in enumerate(keys)}
    cols.update({
        "method": table.column("method"),
        "ok": pc.cast(ok, pa.int64()),
        "diverged": pc.cast(pc.equal(status, "diverged"), pa.int64()),
        "failed": pc.cast(pc.equal(status, "failed"), pa.int64()),
        # the ISE of a case that converged, else null (left out of the list below)
        "ise": pc.if_else(ok, pc.cast(table.column("ise_q"), pa.float64()),
                          pa.scalar(None, pa.float64())),
    })
    group = [*(f"k{i}" for i in range(len(keys))), "method"]
    # use_threads=False: the groups and each list keep the rows' order (the numbers
    # below are then the same, bit for bit, as over the rows in file order)
    agg = pa.table(cols).group_by(group, use_threads=False).aggregate([
        ("method", "count", pc.CountOptions(mode="all")), ("ok", "sum"),
        ("diverged", "sum"), ("failed", "sum"), ("ise", "list"),
    ]).to_pylist()

    def order(v):
        return (0, v, "") if isinstance(v, int | float) else (1, 0, str(v))

    def sort_key(g):
        vals = [g[f"k{i}"] for i in range(len(keys))]
        return (*(order(v) for v in vals[1:]), order(vals[0]), g["method"])

    out = []
    for g in sorted(agg, key=sort_key):
        ise = [v for v in g["ise_list"] if v is not None]
        row = {k: g[f"k{i}"] for i, k in enumerate(keys)}
        ci = mean_interval(ise)
        row.update({
            "method": g["method"], "n": g["method_count"],
            "ok": g["ok_sum"], "diverged": g["diverged_sum"], "failed": g["failed_sum"],
            "mean_ise_q": float(np.mean(ise)) if ise else None,
            "ci95_lo_ise_q": ci[0] if ci else None,
            "ci95_hi_ise_q": ci[1] if ci else None,
            "median_ise_q": float(np.median(ise)) if ise else None,
            "worst_ise_q": float(np.max(ise)) if ise else None,
        })
        out.append(row)
    return keys, out


def format_summary(keys: list[str], rows: list[dict[str, Any]]) -> str:
    """The summary as a text table, one line per method and setting, its columns aligned."""
    def f(v):
        return "-" if v is None else f"{v:.4g}"

    def ci(r):
        lo, hi = r.get("ci95_lo_ise_q"), r.get("ci95_hi_ise_q")
        return "-" if lo is None else f"{f(lo)}..{f(hi)}"

    widths = [max(len(k), *(len(str(r[k])) for r in rows)) if rows else len(k) for k in keys]
    # every column as wide as its widest cell: a long name (extrapolate2) shifts no column
    mw = max([10, *(len(r["method"]) for r in rows)])
    cw = max([len("95% CI of mean"), *(len(ci(r)) for r in rows)])
    head = "  ".join(f"{k:<{w}}" for k, w in zip(keys, widths, strict=True))
    lines = [f"{head}  {'method':<{mw}} {'n':>4} {'ok':>4} {'div':>4} {'fail':>4} "
             f"{'mean ISE q':>11} {'95% CI of mean':>{cw}} {'median':>11} {'worst':>11}"]
    for r in rows:
        cells = "  ".join(f"{str(r[k]):<{w}}" for k, w in zip(keys, widths, strict=True))
        lines.append(f"{cells}  {r['method']:<{mw}} {r['n']:>4} {r['ok']:>4} "
                     f"{r['diverged']:>4} {r['failed']:>4} {f(r['mean_ise_q']):>11} "
                     f"{ci(r):>{cw}} {f(r['median_ise_q']):>11} {f(r['worst_ise_q']):>11}")
    lines.append("(ISE of q in rad^2 s, over the cases that converged; div = diverged cases; "
                 "95% CI: a seeded bootstrap of the mean over those cases, e.g. the seeds)")
    return "\n".join(lines)


def _series(keys: list[str], rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Rows split into series: one per method and value of the keys after the first."""
    out: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        rest = ", ".join(f"{k}={r[k]}" for k in keys[1:])
        out.setdefault(r["method"] + (f" ({rest})" if rest else ""), []).append(r)
    return out


#: one marker shape per method, so the series differ also without colour
_MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">"]


def plot_summary(keys: list[str], rows: list[dict[str, Any]], path: str):
    """Median ISE against the first key per series; log scale where it spans decades.

    The band reaches from the mean to the worst case.  A diverged case has no
    ISE to draw, so the cases that diverged or failed get a strip of their own
    above the plot: one row per series (method and setting), an ``x`` where
    some case diverged and a hollow square where one failed, with the count
    out of the cases at that value when there are several (seeds).  On the
    curve a hollow ring marks a median taken over fewer cases than ran.
    Returns the matplotlib Figure.
    """
    try:
        # the object-oriented API needs no backend: nothing is forced on a notebook's pyplot
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
    except ImportError:
        raise ConfigError("--plot needs matplotlib: pip install -e '.[plot]'") from None
    from telerecon.palette import method_colors

    by = keys[0]
    series = _series(keys, rows)
    bad_series = [n for n, rs in series.items() if any(r["diverged"] or r["failed"] for r in rs)]
    fig = Figure(figsize=(8, 4.5 + 0.22 * len(bad_series)))
    if bad_series:
        strip, ax = fig.subplots(2, 1, sharex=True, gridspec_kw={
            "height_ratios": [0.6 + 0.3 * len(bad_series), 4.5]})
    else:
        strip, ax = None, fig.subplots()
    methods = list(dict.fromkeys(r["method"] for r in rows))
    colors = method_colors(methods)
    numeric = all(isinstance(r[by], int | float) for r in rows)
    ticks = sorted({str(r[by]) for r in rows}) if not numeric else None
    styles = ["-", "--", ":", "-."]
    # one line style per setting (the values of the keys after the first), one marker per method
    settings = list(dict.fromkeys(tuple(rs[0][k] for k in keys[1:]) for rs in series.values()))
    allv = []
    rings = False  # some median leaves out cases that diverged or failed
    for name, rs in series.items():
        x = [r[by] if numeric else ticks.index(str(r[by])) for r in rs]
        c = [v / 255 for v in colors[rs[0]["method"]]]
        mk = _MARKERS[methods.index(rs[0]["method"]) % len(_MARKERS)]
        ls = styles[settings.index(tuple(rs[0][k] for k in keys[1:])) % len(styles)]
        pts = [(a, r) for a, r in zip(x, rs, strict=True) if r["median_ise_q"] is not None]
        if pts:
            xv = [a for a, _ in pts]
            yv = [r["median_ise_q"] for _, r in pts]
            allv += yv
            ax.plot(xv, yv, marker=mk, ms=4, ls=ls, color=c, label=name)
            if len(pts) > 1:
                lo = [min(r["mean_ise_q"], r["median_ise_q"]) for _, r in pts]
                ax.fill_between(xv, lo, [r["worst_ise_q"] for _, r in pts], color=c,
                                alpha=0.12, lw=0)
            part = [(a, r["median_ise_q"]) for a, r in pts if r["ok"] < r["n"]]
            rings = rings or bool(part)
            if part:
                ax.plot(*zip(*part, strict=True), "o", ms=10, mfc="none", mec=c, mew=1.2,
                        ls="none", gid=f"partial:{name}")
        if name in bad_series:
            row = len(bad_series) - 1 - bad_series.index(name)  # the first series on top
            for kind, marker, dy, style in (("diverged", "x", 2, {"mew": 2}),
                                            ("failed", "s", -8, {"mfc": "none", "mew": 1.5})):
                hit = [(a, r) for a, r in zip(x, rs, strict=True) if r[kind]]
                if not hit:
                    continue
                strip.plot([a for a, _ in hit], [row] * len(hit), marker, color=c, ms=7,
                           ls="none", gid=f"{kind}:{name}", **style)
                for a, r in hit:
                    if r["n"] > 1:  # of one case, the marker says it all
                        strip.annotate(f"{r[kind]}/{r['n']}", (a, row), xytext=(6, dy),
                                       textcoords="offset points", fontsize=6, color=c)
    pos = [v for v in allv if v > 0]
    if pos and max(pos) / min(pos) > 100:
        ax.set_yscale("log")
    ax.set_xlabel(by)
    ax.set_ylabel("median ISE of q (rad$^2$ s)")
    if not numeric:
        ax.set_xticks(range(len(ticks)), ticks)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2)
    if strip is not None:
        strip.set_yticks(range(len(bad_series)), list(reversed(bad_series)), fontsize=6)
        strip.set_ylim(-0.6, len(bad_series) - 0.4)
        strip.grid(alpha=0.3, axis="x")
        strip.set_title("cases that diverged or failed (count / cases where several ran)",
                        fontsize=8)
        keys_ = [Line2D([], [], marker="x", color="k", ls="none", mew=2, label="diverged"),
                 Line2D([], [], marker="s", color="k", mfc="none", ls="none", label="failed")]
        if rings:
            keys_.append(Line2D([], [], marker="o", color="k", mfc="none", ms=10, ls="none",
                                label="median of the rest"))
        strip.legend(handles=keys_, fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    return fig


def log_summary(keys: list[str], rows: list[dict[str, Any]], save: str) -> None:
    """The summary in Rerun: one series per method (and other key) against the first key.

    The swept value is the timeline: a sequence when every value is an
    integer, else a duration whose "seconds" are the value itself.
    """
    import rerun as rr
    import rerun.blueprint as rrb

    from telerecon.palette import method_colors
    from telerecon.rrlog import case_path
    from telerecon.sinks import Sink

    by = keys[0]
    views = [rrb.TimeSeriesView(name=f"{s} ISE of q vs {by}", origin=f"/summary/{s}")
             for s in ("median", "mean", "worst")]
    sink = Sink("summary", save=save)
    rec = sink.open(rrb.Blueprint(rrb.Vertical(*views)))
    colors = method_colors(list(dict.fromkeys(r["method"] for r in rows)))
    ok = False
    try:
        for name, rs in _series(keys, rows).items():
            rs = [r for r in rs if r["median_ise_q"] is not None and isinstance(r[by], int | float)]
            if not rs:
                continue
            xs = [r[by] for r in rs]
            if all(float(x).is_integer() for x in xs):
                idx = rr.TimeColumn(by, sequence=[int(x) for x in xs])
            else:
                ns = np.round(np.asarray(xs, float) * 1e9).astype(np.int64)
                idx = rr.TimeColumn(by, duration=ns.astype("timedelta64[ns]"))
            for stat in ("median", "mean", "worst"):
                path = f"summary/{stat}/{case_path(name)}"
                rec.log(path, rr.SeriesLines(names=[f"{name} {stat}"],
                                             colors=[colors[rs[0]["method"]]]),
                        static=True)
                rr.send_columns(path, indexes=[idx], columns=rr.Scalars.columns(
                    scalars=[r[f"{stat}_ise_q"] for r in rs]), recording=rec)
        ok = True
    finally:
        sink.close(ok)
