"""Each time-series panel's legend sits in the corner its curves leave most free.

The logger keeps a bounded envelope per panel (rrlog.LegendTally) and, once a run is
logged, sends the blueprint again with each legend there.  Checked here against the
curves read back from the saved file, drawn on a pixel grid: an independent measure
of how much line each corner's legend would hide.
"""

from __future__ import annotations

import numpy as np
import pytest
import rerun.blueprint as rrb

import telerecon as tr
from telerecon import rrlog
from telerecon.rrread import legend_corners, read_all_scalars, time_axes

C = rrb.Corner2D


def test_the_tally_picks_the_corner_a_decaying_curve_leaves_free():
    t = np.linspace(0.0, 10.0, 2001)
    for sign, busy in ((1.0, C.RightBottom), (-1.0, C.RightTop)):
        # exp(-t) starts at the top left and lies along the bottom from then on, so the
        # bottom right holds its line and the top right is free; mirrored, the reverse
        tally = rrlog.LegendTally(1, 10.0)
        tally.add(0, t, sign * np.exp(-t))
        free = C.RightTop if sign > 0 else C.RightBottom
        assert tally.corner() == free
        occ = tally.occupancy()
        assert occ[free] == 0.0 < occ[busy]


def test_a_tally_without_data_keeps_rerun_s_default_corner():
    tally = rrlog.LegendTally(2, 5.0)
    tally.add(1, np.array([1.0, 2.0]), np.array([np.nan, np.inf]))
    assert tally.corner() == C.RightTop


def _ink(series: list[tuple[np.ndarray, np.ndarray]], t_end: float, w: int = 320,
         h: int = 120) -> np.ndarray:
    """The curves drawn as lines on a w x h grid over [0, t_end] x their value range."""
    vals = np.concatenate([v for _, v in series])
    lo, hi = vals.min(), vals.max()
    span = (hi - lo) or 1.0
    cover = np.zeros((h + 1, w + 1), dtype=np.int64)  # how many segments ink each pixel
    for t, v in series:
        x = np.clip((t / t_end * w).astype(int), 0, w - 1)
        y = np.clip(((v - lo) / span * (h - 1)).round().astype(int), 0, h - 1)
        # each segment inks the rows between its ends in its columns: the rectangle
        # [a, b] x [x0, x1], its corners added to a difference grid (summed below)
        on = x[1:] >= x[:-1]  # (a segment back in time has no columns)
        a, b = np.minimum(y[:-1], y[1:])[on], np.maximum(y[:-1], y[1:])[on] + 1
        x0, x1 = x[:-1][on], x[1:][on] + 1
        for rows, cols, sign in ((a, x0, 1), (b, x0, -1), (a, x1, -1), (b, x1, 1)):
            np.add.at(cover, (rows, cols), sign)
    return cover.cumsum(axis=0).cumsum(axis=1)[:h, :w] > 0


def _hidden(img: np.ndarray, corner: str) -> float:
    """The share of the legend's box, at ``corner``, that holds ink."""
    h, w = img.shape
    bw, bh = (round(f * s) for f, s in zip(rrlog.LEGEND_BOX, (w, h), strict=True))
    rows = slice(h - bh, h) if "Top" in corner else slice(0, bh)  # row 0 is the lowest value
    cols = slice(w - bw, w) if "Right" in corner else slice(0, bw)
    return float(img[rows, cols].mean())


@pytest.mark.parametrize("gravity", [9.81, 0.0])
def test_every_legend_hides_no_more_than_the_best_corner(tmp_path, gravity):
    # the demo's runs, shorter: with gravity proposed and no_torque diverge (from 8.7 s),
    # without they converge, so the curves leave different corners free.  On 15 s the
    # chosen corners hide at most 0.007 of a box more than the best (0.008 on 30 s; the
    # tolerance is 0.03), and six or more of the twelve leave Rerun's default corner
    cfg = tr.scenario("ideal", {"sim.gravity": gravity, "sim.T": 15.0}).config
    path = tmp_path / "run.rrd"
    tr.run(cfg, viewer=tr.Viewer(save=str(path)))
    corners = legend_corners(path)
    data = read_all_scalars(path)
    specs = rrlog._panel_specs("", cfg, rrlog.joint_names(cfg))
    assert set(corners) == {name for name, _ in specs}
    # and every time axis shows the whole run, not the last samples it followed
    assert time_axes(path) == dict.fromkeys(corners, (0.0, cfg.sim.T))
    for name, paths in specs:
        img = _ink([(data[p][0], data[p][1][:, 0]) for p in paths if p in data], cfg.sim.T)
        hidden = {c.name: _hidden(img, c.name) for c in rrlog.CORNERS}
        # the tally's envelope is 64 bins wide, the grid 320 pixels: a few pixels apart
        assert hidden[corners[name]] <= min(hidden.values()) + 0.03, (name, hidden)
    # the choice follows the data: not every legend stays in Rerun's default corner
    assert set(corners.values()) != {"RightTop"}
