"""The paper's figures from the runs: each a 2 x 2 grid (columns: gravity; rows: SMDO reading).

Each panel is drawn by one function ``draw(ex, ax, g, v)`` that plots and
returns the arrays it plotted, from which the panel's y range is set (robust
to a diverged method's spike).  matplotlib is imported only here, and only a
bare ``Figure``: no backend is selected for the process.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from telerecon.engine import CaseResult
from telerecon.files import atomic_path
from telerecon.local.registry import BASELINES

from . import plan
from .experiments import Exp, Experiments
from .plan import FIG8_DELAYS, GRAVITY, VARIANTS
from .results import METHODS, TunedResult, true_eta

STEP = 20  # plot every 20th sample (50 Hz): the curves, not the file size
JOINTS = ((0, "-"), (1, "--"))  # joint a solid, joint b dashed
SITUATIONS = (("ideal", (0.2, 0.2, 0.2)), ("disturbance", (0.85, 0.33, 0.1)),
              ("uncertainty", (0.3, 0.5, 0.8)))
DELAY_COLORS = ((0.2, 0.6, 0.2), (0.2, 0.3, 0.8), (0.8, 0.2, 0.2))

Draw = Callable[[Any, float, str], list[np.ndarray]]


def _rgb(x: tuple[int, int, int]) -> tuple[float, ...]:
    return tuple(v / 255 for v in x)


def _robust_ylim(ax: Any, arrays: list[np.ndarray]) -> None:
    vals = np.concatenate([a[np.isfinite(a)].ravel() for a in arrays if a.size])
    if vals.size == 0:
        return
    lo, hi = np.percentile(vals, [0.5, 99.5])
    pad = 0.1 * (hi - lo or 1.0)
    ax.set_ylim(lo - pad, hi + pad)


#: the figures' margins (fractions of the figure), fixed: what tight_layout found for
#: every figure of the report, full length and short, with room to spare for wider tick
#: labels.  tight_layout laid out every tick label and legend once more before the
#: drawing: about 40 % of the figures' time
GRID_MARGINS = {"left": 0.08, "right": 0.99, "bottom": 0.09, "top": 0.9, "wspace": 0.2,
                "hspace": 0.18}
TUNED_MARGINS = {"left": 0.08, "right": 0.99, "bottom": 0.165, "top": 0.82, "wspace": 0.2}


def _save(fig: Any, path: Path, margins: dict[str, float]) -> None:
    fig.subplots_adjust(**margins)
    # a bare Figure renders with Agg on savefig: no backend is selected for the process
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def _grid_figure(path: Path, title: str, draw: Draw) -> None:
    """A 2 x 2 figure: columns gravity 9.81 | 0, rows SMDO reading printed | k_scaled."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 6.5))
    axes = fig.subplots(2, 2, sharex=True)
    for (i, v), (j, g) in itertools.product(enumerate(VARIANTS), enumerate(GRAVITY)):
        ax = axes[i, j]
        plotted = draw(ax, g, v)
        _robust_ylim(ax, plotted)
        ax.set_title(f"g = {g:g} m/s$^2$, SMDO {v}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        if i == 1:
            ax.set_xlabel("t (s)")
    fig.suptitle(title, fontsize=11)
    _save(fig, path, GRID_MARGINS)


def _figure_values(ex: Experiments) -> dict[str, Any]:
    """The settings the figure titles quote, from the configs that ran."""
    ic = ex.result(Exp("ideal", GRAVITY[0], VARIANTS[0])).config
    cc = ex.result(Exp("compare", GRAVITY[0], VARIANTS[0])).config
    return {"d": ic.channel.delay, "Kp": ic.local.Kp, "compare_d": cc.channel.delay,
            "compare_Kp": cc.local.Kp, "delays": ", ".join(f"{d:g}" for d in FIG8_DELAYS),
            "baseline": plan.FIG_BASELINE}


def _label_div(r: CaseResult, m: str, j: int) -> str:
    """' (diverged at X s)' on joint a's label of a method that diverged."""
    met = r.metrics[m]
    return f" (diverged at {met['diverged_at']:.1f} s)" if j == 0 and met["diverged"] else ""


# ---------------------------------------------------------------------- the panels


def draw_torque(ex: Experiments, ax: Any, g: float, v: str) -> list[np.ndarray]:
    """Fig. 2: tau and the SMDO's tau_hat."""
    from telerecon.palette import SMDO_COLOR

    r = ex.result(Exp("ideal", g, v))
    t = r.remote.t[::STEP]
    ys = []
    for j, ls in JOINTS:
        ax.plot(t, r.remote.tau[::STEP, j], "k", ls=ls, lw=1, label=f"tau_{'ab'[j]}")
        ax.plot(t, r.remote.tau_hat[::STEP, j], color=_rgb(SMDO_COLOR), ls=ls, lw=1,
                label=f"tau_hat_{'ab'[j]}")
        ys += [r.remote.tau[::STEP, j], r.remote.tau_hat[::STEP, j]]
    ax.set_ylabel("N m")
    return ys


def draw_joint(quantity: str, ex: Experiments, ax: Any, g: float, v: str) -> list[np.ndarray]:
    """Figs. 3-4: q (``x1``) or qd (``x2``), and the proposed observer's and baselines'."""
    from telerecon.palette import method_color

    r = ex.result(Exp("ideal", g, v))
    t = r.remote.t[::STEP]
    true = r.remote.q if quantity == "x1" else r.remote.qd
    ys = []
    for j, ls in JOINTS:
        nm = ("q" if quantity == "x1" else "qd") + f"_{'ab'[j]}"
        ax.plot(t, true[::STEP, j], "k", ls=ls, lw=1, label=nm)
        ys.append(true[::STEP, j])
        for m in ("proposed", *BASELINES):
            if m not in r.local.x1:
                continue
            est = r.local.x1[m] if quantity == "x1" else r.local.x2[m]
            ax.plot(t, est[::STEP, j], color=_rgb(method_color(m)), ls=ls,
                    lw=1 if m == "proposed" else 0.7,
                    label=f"{m} {quantity}_{'ab'[j]}" + _label_div(r, m, j))
            ys.append(est[::STEP, j])
    ax.set_ylabel("rad" if quantity == "x1" else "rad/s")
    return ys


def draw_e2(ex: Experiments, ax: Any, g: float, v: str) -> list[np.ndarray]:
    """Fig. 5: e2 = eta - etahat in the three situations."""
    ys = []
    for name, col in SITUATIONS:
        r = ex.result(Exp(name, g, v))
        e2 = (true_eta(r) - r.remote.eta_hat)[::STEP]
        for j, ls in JOINTS:
            ax.plot(r.remote.t[::STEP], e2[:, j], color=col, ls=ls, lw=0.8,
                    label=f"{name} e2_{'ab'[j]}")
            ys.append(e2[r.remote.t[::STEP] >= 1.0, j])  # the start-up transient aside
    return ys


def _draw_errors(ax: Any, r: CaseResult, true: np.ndarray, x: dict[str, np.ndarray],
                 col: tuple[float, ...], who: Callable[[str], str], which: str
                 ) -> list[np.ndarray]:
    """One run's error ``true - x[m]`` of the proposed observer (solid/dashed) and of the
    plan's figure baseline (dotted), in colour ``col``."""
    ys = []
    for m, style in (("proposed", ("-", "--")), (plan.FIG_BASELINE, (":", ":"))):
        if m not in r.local.x1:
            continue
        e = (true - x[m])[::STEP]
        for j, ls in zip((0, 1), style, strict=True):
            ax.plot(r.remote.t[::STEP], e[:, j], color=col, ls=ls,
                    lw=0.8 if m == "proposed" else 0.6,
                    label=f"{who(m)} {which}_{'ab'[j]}" + _label_div(r, m, j))
            ys.append(e[:, j])
    return ys


def draw_eps(which: str, ex: Experiments, ax: Any, g: float, v: str) -> list[np.ndarray]:
    """Figs. 6-7: eps1 (``eps1``) or eps2 (``eps2``) in the three situations."""
    ys = []
    for name, col in SITUATIONS:
        r = ex.result(Exp(name, g, v))
        true, x = ((r.remote.q, r.local.x1) if which == "eps1" else (r.remote.qd, r.local.x2))
        ys += _draw_errors(ax, r, true, x, col,
                           lambda m, name=name: name if m == "proposed" else f"{name} {m}",
                           which)
    ax.set_ylabel("rad" if which == "eps1" else "rad/s")
    return ys


def draw_delays(ex: Experiments, ax: Any, g: float, v: str) -> list[np.ndarray]:
    """Fig. 8: eps1 at each delay."""
    ys = []
    for d, col in zip(FIG8_DELAYS, DELAY_COLORS, strict=True):
        r = ex.result(Exp("delays", g, v, delay=d))
        ys += _draw_errors(ax, r, r.remote.q, r.local.x1, col,
                           lambda m, d=d: f"d = {d:g} s" + ("" if m == "proposed" else f" {m}"),
                           "eps1")
    ax.set_ylabel("rad")
    return ys


def draw_methods(ex: Experiments, ax: Any, g: float, v: str) -> list[np.ndarray]:
    """Fig. 9: eps1 of every method of Table 1 and every baseline."""
    from telerecon.palette import method_color

    r = ex.result(Exp("compare", g, v))
    ys = []
    for m in (*METHODS, *BASELINES):
        if m not in r.local.x1:
            continue
        e = (r.remote.q - r.local.x1[m])[::STEP]
        for j, ls in JOINTS:
            ax.plot(r.remote.t[::STEP], e[:, j], color=_rgb(method_color(m)), ls=ls, lw=0.8,
                    label=f"{m} eps1_{'ab'[j]}" + _label_div(r, m, j))
            ys.append(e[:, j])
    ax.set_ylabel("rad")
    return ys


#: each figure of plan.FIGURES and the function drawing its panels
DRAWS = {"fig2_torque.png": draw_torque, "fig3_angles.png": partial(draw_joint, "x1"),
         "fig4_velocities.png": partial(draw_joint, "x2"), "fig5_e2.png": draw_e2,
         "fig6_eps1.png": partial(draw_eps, "eps1"), "fig7_eps2.png": partial(draw_eps, "eps2"),
         "fig8_delays.png": draw_delays, "fig9_methods.png": draw_methods}


# ---------------------------------------------------------------------- the files


def make_figures(ex: Experiments, out: Path, tuned: dict[float, TunedResult]) -> list[str]:
    """Every figure of the plan into ``out``, then the tuned one; their file names."""
    values = _figure_values(ex)
    files = []
    for name, title in plan.FIGURES.items():
        _grid_figure(out / name, title.format(**values), partial(DRAWS[name], ex))
        files.append(name)
    files.append(_tuned_figure(ex, out, tuned))
    return files


def _tuned_panel(ex: Experiments, ax: Any, g: float, tuned: TunedResult) -> None:
    """tau, tau_hat with the printed gains, and tau_hat with the searched ones, at one g."""
    from telerecon.palette import SMDO_COLOR

    printed = ex.result(Exp("ideal", g, "printed"))
    tr = ex.result(Exp("ideal", g, tuned=True))
    t = printed.remote.t[::STEP]
    ys = []
    for j, ls in JOINTS:
        ax.plot(t, printed.remote.tau[::STEP, j], "k", ls=ls, lw=1, label=f"tau_{'ab'[j]}")
        ax.plot(t, printed.remote.tau_hat[::STEP, j], color=(0.7, 0.7, 0.7), ls=ls, lw=1,
                label=f"tau_hat_{'ab'[j]} printed gains")
        ax.plot(t, tr.remote.tau_hat[::STEP, j], color=_rgb(SMDO_COLOR), ls=ls, lw=1,
                label=f"tau_hat_{'ab'[j]} tuned")
        ys += [printed.remote.tau[::STEP, j], tr.remote.tau_hat[::STEP, j]]
    _robust_ylim(ax, [y[t >= 1.0] for y in ys])
    b = tuned.best
    ax.set_title(f"g = {g:g}: tuned {b.variant} l1 = l2 = {b.lambda1:g}, "
                 f"l3 = {b.lambda3:g}, l4 = {b.lambda4:g}", fontsize=9)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("N m")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _tuned_figure(ex: Experiments, out: Path, tuned: dict[float, TunedResult]) -> str:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.6))
    axes = fig.subplots(1, 2, sharex=True)
    for ax, g in zip(axes, GRAVITY, strict=True):
        _tuned_panel(ex, ax, g, tuned[g])
    fig.suptitle(plan.TUNED_FIGURE.format(**_figure_values(ex)), fontsize=11)
    name = "fig2_tuned.png"
    _save(fig, out / name, TUNED_MARGINS)
    return name
