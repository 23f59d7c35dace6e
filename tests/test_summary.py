"""Summaries of sweep results, on a small table made by hand."""

import numpy as np
import pyarrow as pa
import pytest

from telerecon.config import ConfigError
from telerecon.summary import format_summary, summarize


def _row(delay, gravity, seed, method, ise, status="ok"):
    return {"channel.delay": delay, "sim.gravity": gravity, "seed": seed, "method": method,
            "case": f"d={delay},g={gravity}", "case_id": f"{delay}-{gravity}-{seed}",
            "elapsed_s": 0.1, "status": status,
            "error": "boom" if status == "failed" else None,
            "ise_q": ise if status == "ok" else None, "ise_qd": None, "peak_q_err": None,
            "diverged": status == "diverged", "diverged_at": 3.0 if status == "diverged"
            else None, "tau_rel_rmse": [0.1, 0.2], "tau_rel_rmse_settled": None}


ROWS = [
    _row(1.0, 9.81, 0, "proposed", 1.0), _row(1.0, 9.81, 1, "proposed", 2.0),
    _row(1.0, 9.81, 2, "proposed", 6.0),
    _row(0.5, 9.81, 0, "proposed", 0.5), _row(0.5, 9.81, 1, "proposed", None, "diverged"),
    _row(0.5, 9.81, 2, "proposed", None, "failed"),
    _row(1.0, 9.81, 0, "hgp", None, "diverged"), _row(1.0, 9.81, 1, "hgp", None, "diverged"),
    _row(0.5, 0.0, 0, "proposed", 0.25), _row(0.5, 0.0, 0, "hgp", 4.0),
]


@pytest.fixture
def table():
    return pa.Table.from_pylist(ROWS)


def test_one_key_groups_seeds_and_other_keys(table):
    keys, rows = summarize(table, "channel.delay")
    assert keys == ["channel.delay"]
    by = {(r["channel.delay"], r["method"]): r for r in rows}
    # sorted by the key's value, then the method name
    assert [(r["channel.delay"], r["method"]) for r in rows] == [
        (0.5, "hgp"), (0.5, "proposed"), (1.0, "hgp"), (1.0, "proposed")]
    p = by[1.0, "proposed"]
    assert (p["n"], p["ok"], p["diverged"], p["failed"]) == (3, 3, 0, 0)
    assert p["mean_ise_q"] == pytest.approx(3.0)
    assert p["median_ise_q"] == pytest.approx(2.0)
    assert p["worst_ise_q"] == pytest.approx(6.0)
    # only the converged cases count in the ISE; the others are counted
    p = by[0.5, "proposed"]
    assert (p["n"], p["ok"], p["diverged"], p["failed"]) == (4, 2, 1, 1)
    assert p["mean_ise_q"] == pytest.approx(0.375) and p["worst_ise_q"] == pytest.approx(0.5)
    h = by[1.0, "hgp"]
    assert (h["n"], h["ok"], h["diverged"]) == (2, 0, 2)
    assert h["mean_ise_q"] is h["median_ise_q"] is h["worst_ise_q"] is None


def test_several_keys_split_the_groups(table):
    keys, rows = summarize(table, "channel.delay, sim.gravity")
    assert keys == ["channel.delay", "sim.gravity"]
    # the later keys vary slowest, so each series (one gravity) runs along the x axis
    assert [(r["sim.gravity"], r["channel.delay"], r["method"]) for r in rows] == [
        (0.0, 0.5, "hgp"), (0.0, 0.5, "proposed"), (9.81, 0.5, "proposed"),
        (9.81, 1.0, "hgp"), (9.81, 1.0, "proposed")]
    g0 = rows[1]
    assert g0["n"] == 1 and g0["mean_ise_q"] == pytest.approx(0.25)
    assert summarize(table, ["channel.delay", "sim.gravity"]) == (keys, rows)


def test_the_default_key_is_the_first_swept_column(table):
    assert summarize(table) == summarize(table, "channel.delay")


def test_numbers_sort_by_value_and_text_by_its_characters():
    rows = [_row(d, 0.0, 0, "proposed", 1.0) for d in (10.0, 2.0, -1.0)]
    _, out = summarize(pa.Table.from_pylist(rows), "channel.delay")
    assert [r["channel.delay"] for r in out] == [-1.0, 2.0, 10.0]
    # a column that mixes numbers and words is text throughout (see test_sweep)
    text = [{**r, "channel.delay": v} for r, v in zip(rows, ("abc", "10", "2"), strict=True)]
    _, out = summarize(pa.Table.from_pylist(text), "channel.delay")
    assert [r["channel.delay"] for r in out] == ["10", "2", "abc"]


def test_bad_keys_are_one_line_errors(table):
    with pytest.raises(ConfigError, match=r"--by sim\.T: not a column of the results "
                                          r"\(swept: channel\.delay, sim\.gravity\)"):
        summarize(table, "sim.T")
    bare = pa.Table.from_pylist([{k: v for k, v in r.items()
                                  if k not in ("channel.delay", "sim.gravity")} for r in ROWS])
    with pytest.raises(ConfigError, match="the results sweep no key"):
        summarize(bare)


def test_format_summary_prints_one_line_per_group(table):
    keys, rows = summarize(table, "channel.delay")
    text = format_summary(keys, rows)
    lines = text.splitlines()
    assert lines[0].split() == ["channel.delay", "method", "n", "ok", "div", "fail",
                                "mean", "ISE", "q", "95%", "CI", "of", "mean", "median", "worst"]
    assert len(lines) == 1 + len(rows) + 1 and lines[-1].startswith("(ISE of q in rad^2 s")
    lo, hi = rows[1]["ci95_lo_ise_q"], rows[1]["ci95_hi_ise_q"]
    assert lines[2].split() == ["0.5", "proposed", "4", "2", "1", "1", "0.375",
                                f"{lo:.4g}..{hi:.4g}", "0.375", "0.5"]
    lo, hi = rows[3]["ci95_lo_ise_q"], rows[3]["ci95_hi_ise_q"]
    assert lines[4].split() == ["1.0", "proposed", "3", "3", "0", "0", "3",
                                f"{lo:.4g}..{hi:.4g}", "2", "6"]
    assert lines[3].split() == ["1.0", "hgp", "2", "0", "2", "0", "-", "-", "-", "-"]
    # the columns line up
    assert len({line.index("proposed") for line in lines if "proposed" in line}) == 1
    assert format_summary(keys, []).splitlines()[0] == lines[0]


def _column_ends(line: str) -> list[int]:
    """Where the right-aligned cells of a line (n ... worst, the last eight) end."""
    import re

    for title in ("mean ISE q", "95% CI of mean"):  # the header's two titles of several words
        line = line.replace(title, title.replace(" ", "_"))
    return [m.end() for m in re.finditer(r"\S+", line)][-8:]


def test_long_method_names_shift_no_column():
    """extrapolate2 (12 characters) pushed its row's numbers two places right of the header."""
    names = ["proposed", "hold", "extrapolate", "extrapolate2", "hgp"]
    rows = [_row(d, 9.81, s, m, 0.1 * (1 + s) * (1 + i)) for d in (0.5, 1.0)
            for i, m in enumerate(names) for s in range(3)]
    rows += [_row(2.0, 9.81, 0, "extrapolate2", None, "diverged"), _row(2.0, 9.81, 0, "hgp", 1.0)]
    lines = format_summary(*summarize(pa.Table.from_pylist(rows), "channel.delay")).splitlines()
    table = lines[:-1]
    assert len(table) == 1 + 2 * len(names) + 2
    # every row's cells end where the header's do: the numbers sit under their titles
    ends = [_column_ends(line) for line in table]
    assert all(e == ends[0] for e in ends), "\n".join(table)
    assert {line.index(" ", line.index("extrapolate2")) for line in table
            if "extrapolate2" in line} == {table[0].index("method") + len("extrapolate2")}


def test_a_real_sweep_with_extrapolate2_prints_aligned_columns(cli, tmp_path):
    out = tmp_path / "r.parquet"
    p = cli("sweep", "ideal", "--set", "sim.T=3", "--set",
            'local.methods=["proposed","extrapolate2"]', "--grid", "channel.delay=0.5,1",
            "--seeds", "2", "--workers", "1", "--out", str(out))
    assert p.returncode == 0, p.stderr
    p = cli("summarize", str(out))
    assert p.returncode == 0, p.stderr
    table = p.stdout.splitlines()[:-1]
    assert sum("extrapolate2" in line for line in table) == 2 and len(table) == 5
    ends = [_column_ends(line) for line in table]
    assert all(e == ends[0] for e in ends), p.stdout


def test_the_mean_has_a_seeded_bootstrap_interval_over_the_seeds(table):
    from scipy.stats import bootstrap

    keys, rows = summarize(table, "channel.delay")
    by = {(r["channel.delay"], r["method"]): r for r in rows}
    p = by[1.0, "proposed"]  # ISE 1, 2, 6 over three seeds
    assert p["ci95_lo_ise_q"] <= p["mean_ise_q"] <= p["ci95_hi_ise_q"]
    assert 1.0 <= p["ci95_lo_ise_q"] < p["ci95_hi_ise_q"] <= 6.0
    ref = bootstrap((np.array([1.0, 2.0, 6.0]),), np.mean, n_resamples=9999, method="BCa",
                    rng=np.random.default_rng(0)).confidence_interval
    assert (p["ci95_lo_ise_q"], p["ci95_hi_ise_q"]) == (ref.low, ref.high)
    # deterministic: the same results, the same numbers bit for bit (also in another order)
    assert summarize(table, "channel.delay") == (keys, rows)
    again = summarize(pa.Table.from_pylist(ROWS[::-1]), "channel.delay")[1]
    assert [(r["ci95_lo_ise_q"], r["ci95_hi_ise_q"]) for r in again if r["ok"] > 1] == [
        (r["ci95_lo_ise_q"], r["ci95_hi_ise_q"]) for r in rows if r["ok"] > 1]
    # fewer than two converged cases: no interval; equal values: the value itself
    assert by[0.5, "hgp"]["ci95_lo_ise_q"] is None and by[1.0, "hgp"]["ci95_hi_ise_q"] is None
    same = pa.Table.from_pylist([_row(1.0, 0.0, s, "hold", 0.5) for s in range(4)])
    (r,) = summarize(same, "channel.delay")[1]
    assert (r["ci95_lo_ise_q"], r["ci95_hi_ise_q"]) == (0.5, 0.5)


def _strip_marks(fig):
    """gid -> x positions of the marks on the plot (diverged:, failed:, partial: series)."""
    return {ln.get_gid(): list(ln.get_xdata()) for ax in fig.axes for ln in ax.get_lines()
            if ln.get_gid()}


def test_the_plot_marks_diverged_and_failed_cases_per_method_and_setting(table, tmp_path):
    pytest.importorskip("matplotlib")
    from telerecon.summary import plot_summary

    keys, rows = summarize(table, "channel.delay,sim.gravity")
    fig = plot_summary(keys, rows, str(tmp_path / "s.png"))
    assert (tmp_path / "s.png").stat().st_size > 1000
    marks = _strip_marks(fig)
    # each series (method and gravity) has its own marks, where its own cases diverged
    assert marks == {
        "diverged:proposed (sim.gravity=9.81)": [0.5],
        "failed:proposed (sim.gravity=9.81)": [0.5],
        "diverged:hgp (sim.gravity=9.81)": [1.0],
        # its median at 0.5 is over the one of its three cases that converged
        "partial:proposed (sim.gravity=9.81)": [0.5],
    }
    strip, main = fig.axes
    assert [t.get_text() for t in strip.get_yticklabels()] == [
        "hgp (sim.gravity=9.81)", "proposed (sim.gravity=9.81)"]
    # counts out of the cases at that value: 1 of 3 diverged and 1 of 3 failed, 2 of 2 diverged
    assert sorted(t.get_text() for t in strip.texts) == ["1/3", "1/3", "2/2"]
    # the same method in two settings: one marker, two line styles
    lines = {ln.get_label(): ln for ln in main.get_lines() if not ln.get_gid()}
    a, b = lines["proposed (sim.gravity=0.0)"], lines["proposed (sim.gravity=9.81)"]
    assert a.get_marker() == b.get_marker() != lines["hgp (sim.gravity=0.0)"].get_marker()
    assert a.get_linestyle() != b.get_linestyle()


def test_no_strip_when_every_case_converged(table, tmp_path):
    pytest.importorskip("matplotlib")
    from telerecon.summary import plot_summary

    ok = pa.Table.from_pylist([r for r in ROWS if r["status"] == "ok"])
    fig = plot_summary(*summarize(ok, "channel.delay"), str(tmp_path / "s.png"))
    assert len(fig.axes) == 1 and _strip_marks(fig) == {}
