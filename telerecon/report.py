"""The reproduction report: every figure and table of the paper's Section 4, beside ours.

``telerecon report [--out docs]`` (``make report``) runs every experiment
under both gravity settings (``sim.gravity`` 9.81 and 0) and both readings of
the SMDO's etahat equation, and writes

* ``REPRODUCTION.md``: each claim of the paper, our number, and a verdict;
* ``fig2_torque.png`` ... ``fig9_methods.png``: the paper's figures, each a
  2 x 2 grid (columns: gravity; rows: SMDO reading);
* ``fig2_tuned.png``: the torque estimate with gains found by a search;
* ``reproduction.json``: every number the report quotes, with the config
  overrides that produced it, so ``telerecon run --json`` can check it.

Verdicts follow fixed rules, stated beside each claim, so they can come out
either way.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from telerecon.config import Config, ConfigError, load_scenario
from telerecon.engine import Case, CaseResult, RemoteCache, run_cases
from telerecon.files import atomic_path, atomic_write_text
from telerecon.local.registry import PAPER
from telerecon.robot import MujocoModel, compile_model, load_spec
from telerecon.robot.nominal import build_nominal

GRAVITY = (9.81, 0.0)
VARIANTS = ("printed", "k_scaled")
METHODS = PAPER
PAPER_TABLE1 = {"proposed": 0.2655, "no_torque": 0.6250, "hgp": 0.3099}
LABELS = {"proposed": "proposed", "no_torque": "without torque estimation",
          "hgp": "high-gain predictor"}

# The search budgets (section "Tuned gains" and "A fair comparison").
SMDO_GRID = {"lambda1": [0.3, 1.0, 3.0, 10.0], "lambda3": [0.3, 3.0, 30.0, 300.0, 3000.0],
             "lambda4": [0.5, 5.0, 50.0, 500.0]}
KP_BUDGET = [round(float(v), 4) for v in np.logspace(-1, 2, 10)]
THETA_BUDGET = [round(float(v), 4) for v in np.logspace(-1.5, 0.5, 10)]
FAIR_DELAYS = (0.5, 1.0, 2.0, 3.0)


@dataclass
class Run:
    """One experiment at one setting: its overrides (on a preset) and result."""

    preset: str
    overrides: dict[str, Any]
    result: CaseResult


def _setting(g: float, variant: str) -> dict[str, Any]:
    return {"sim.gravity": g, "smdo.variant": variant}


class Experiments:
    """Runs presets with overrides, sharing plant trajectories through one cache."""

    def __init__(self, base: dict[str, Any]) -> None:
        self.base = base
        self.cache = RemoteCache(keep=32)  # every plant of the report, ~15 MB each
        self.runs: dict[str, Run] = {}

    def run(self, key: str, preset: str, overrides: dict[str, Any]) -> CaseResult:
        ov = {**overrides, **self.base}
        sc = load_scenario(preset, ov)
        res = run_cases([Case(label, o, cfg) for label, o, cfg in sc.expand()],
                        cache=self.cache)
        for r in res:
            full = {**ov, **r.overrides}
            name = f"{key}[{r.label}]" if r.label else key
            self.runs[name] = Run(preset, full, r)
        return res[0] if len(res) == 1 else res  # type: ignore[return-value]


# ---------------------------------------------------------------------- numbers


def true_eta(res: CaseResult) -> np.ndarray:
    """eta = k^-1 M^-1(q) tau of the true plant, at every sample."""
    cfg = res.config
    plant = MujocoModel(compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt))
    M = plant.mass_matrix_batch(res.remote.q)
    return np.linalg.solve(M, res.remote.tau[..., None])[..., 0] / cfg.smdo.k


def e2_rms(res: CaseResult) -> float:
    """RMS over joints of e2 = eta - etahat for t >= 2d (the settled part)."""
    settled = res.remote.t >= 2 * res.config.channel.delay
    e2 = true_eta(res)[settled] - res.remote.eta_hat[settled]
    return float(np.sqrt(np.mean(e2**2)))


def ise(res: CaseResult, method: str) -> float | None:
    return res.metrics[method]["ise_q"]


def _fmt(v: float | None, nd: int = 4) -> str:
    if v is None:
        return "diverged"
    if v == 0 or 1e-3 <= abs(v) < 1e4:
        return f"{v:.{nd}g}"
    return f"{v:.3e}"


def _status(res: CaseResult, method: str) -> str:
    m = res.metrics[method]
    return f"diverged at {m['diverged_at']:.1f} s" if m["diverged"] else _fmt(m["ise_q"])


# ---------------------------------------------------------------------- verdicts


def _verdict(ok: bool, partly: bool = False) -> str:
    return "reproduced" if ok else ("partly" if partly else "not reproduced")


GRAVITY_REASON = ("with gravity the pendulum modes are fast next to d, and the delayed "
                  "correction destabilises the single-stage observer (see the delay sweep)")
SMDO_REASON = ("the printed gains (l3 = 0.3) limit how fast etahat can move; the estimate "
               "lags the torque (see Tuned gains)")


def claims(ex: Experiments, g: float, v: str) -> list[dict[str, Any]]:
    """The paper's claims at one setting, with our numbers and verdicts."""
    s = f"g={g:g},{v}"
    ideal = ex.runs[f"ideal/{s}"].result
    dist = ex.runs[f"disturbance/{s}"].result
    unc = ex.runs[f"uncertainty/{s}"].result
    comp = ex.runs[f"compare/{s}"].result
    delays = [ex.runs[f"delays/{s}[channel.delay={d}]"].result for d in (1.0, 2.0, 3.0)]
    out = []

    rel = max(ideal.metrics["smdo"]["tau_rel_rmse_settled"])
    out.append({"figure": "Fig. 2", "claim": "the estimates tau_hat coincide with tau",
                "paper": "coincide (visual)", "ours": f"rms(tau - tau_hat)/rms(tau) = {rel:.3f}",
                "rule": "< 0.1 reproduced, < 0.3 partly",
                "verdict": _verdict(rel < 0.1, rel < 0.3),
                "reason": "" if rel < 0.1 else SMDO_REASON})

    p = ideal.metrics["proposed"]
    ok = not p["diverged"] and p["peak_q_err"] is not None and p["peak_q_err"] < 0.05
    out.append({"figure": "Figs. 3-4", "claim": "x1, x2 are in correspondence with q1, q2 "
                "(d = 2 s, Kp = 20)", "paper": "close tracking (visual)",
                "ours": (f"diverged at t = {p['diverged_at']:.1f} s" if p["diverged"] else
                         f"ISE {_fmt(p['ise_q'])}, peak |e1| after 2d {p['peak_q_err']:.3f} rad"),
                "rule": "converges with peak |e1| < 0.05 rad after 2d; converges: partly",
                "verdict": _verdict(ok, not p["diverged"]),
                "reason": GRAVITY_REASON if p["diverged"] and g > 0 else
                ("the reference's corner at t = 60 s is seen d late" if not ok else "")})

    e_i, e_d, e_u = e2_rms(ideal), e2_rms(dist), e2_rms(unc)
    ok = (e_d - e_i) > (e_u - e_i)
    out.append({"figure": "Fig. 5", "claim": "e2 is more sensitive to disturbances than to "
                "model uncertainties", "paper": "visual",
                "ours": f"rms e2 after 2d: ideal {e_i:.3g}, disturbance {e_d:.3g}, "
                        f"uncertainty {e_u:.3g}",
                "rule": "disturbance raises rms e2 more than uncertainty does",
                "verdict": _verdict(ok), "reason": "" if ok else
                "the perturbed nominal model biases etahat more than a 0.02 N m disturbance"})

    i_i, i_d, i_u = ise(ideal, "proposed"), ise(dist, "proposed"), ise(unc, "proposed")
    conv = i_i is not None and i_d is not None and i_u is not None
    ok = conv and max(i_d, i_u) <= 2 * i_i
    out.append({"figure": "Figs. 6-7", "claim": "the state is reconstructed precisely under "
                "disturbance and under model uncertainty", "paper": "visual",
                "ours": f"ISE ideal {_fmt(i_i)}, disturbance {_fmt(i_d)}, uncertainty "
                        f"{_fmt(i_u)}",
                "rule": "both converge within 2x the ideal ISE; both converge: partly",
                "verdict": _verdict(ok, conv), "reason": "" if conv else GRAVITY_REASON})

    isd = [ise(r, "proposed") for r in delays]
    conv = all(v is not None for v in isd)
    ok = conv and isd[0] < isd[1] < isd[2]
    out.append({"figure": "Fig. 8", "claim": "the error grows with the delay (d = 1, 2, 3 s)",
                "paper": "visual", "ours": "ISE " + ", ".join(_fmt(v) for v in isd),
                "rule": "all converge and the ISE increases with d",
                "verdict": _verdict(ok), "reason": "" if conv else GRAVITY_REASON})

    h, pr = ideal.metrics["hgp"], ideal.metrics["proposed"]
    ok = h["diverged"] and not pr["diverged"]
    out.append({"figure": "Sec. 4", "claim": "at d = 2 s, Kp = 20 the high-gain predictor does "
                "not converge and the proposed observer does", "paper": "stated",
                "ours": f"hgp (theta = {ideal.config.local.hgp_theta:g}) "
                        f"{_status(ideal, 'hgp')}; proposed {_status(ideal, 'proposed')}",
                "rule": "hgp diverges and proposed converges",
                "verdict": _verdict(ok),
                "reason": "" if ok else ("both diverge: " + GRAVITY_REASON if h["diverged"]
                                         else "the paper's predictor and its theta are not "
                                         "printed; ours converges at theta = 0.3"
                                         if not pr["diverged"] else GRAVITY_REASON)})

    ip, inn, ih = (ise(comp, m) for m in METHODS)
    ok = ip is not None and inn is not None and ip < inn
    out.append({"figure": "Table 1", "claim": "torque estimation improves the estimate",
                "paper": "0.2655 vs 0.6250 (42 %)",
                "ours": f"{_fmt(ip)} vs {_fmt(inn)}" + (f" ({100 * ip / inn:.0f} %)" if ok
                                                         else ""),
                "rule": "proposed ISE < no_torque ISE", "verdict": _verdict(ok),
                "reason": "" if ok else GRAVITY_REASON})

    ratio = ip / ih if ip is not None and ih is not None else None
    ok = ratio is not None and 0.76 <= ratio <= 0.96
    out.append({"figure": "Table 1", "claim": "the proposed ISE is 14 % below the high-gain "
                "predictor's", "paper": "86 %",
                "ours": f"{100 * ratio:.0f} %" if ratio is not None else
                f"proposed {_fmt(ip)}, hgp {_fmt(ih)}",
                "rule": "76-96 % reproduced, < 100 % partly",
                "verdict": _verdict(ok, ratio is not None and ratio < 1),
                "reason": "" if ok else ("the predictor's theta is not printed; the ratio "
                                         "depends on it (see the fair comparison)"
                                         if ratio is not None else GRAVITY_REASON)})

    ok = ip is not None and abs(ip / PAPER_TABLE1["proposed"] - 1) <= 0.25
    part = ip is not None and 1 / 3 <= ip / PAPER_TABLE1["proposed"] <= 3
    out.append({"figure": "Table 1", "claim": "proposed ISE 0.2655 (absolute)",
                "paper": "0.2655", "ours": _fmt(ip), "rule": "within 25 %; within 3x partly",
                "verdict": _verdict(ok, part), "reason": "" if part else
                (GRAVITY_REASON if ip is None else "")})
    return out


# ---------------------------------------------------------------------- searches


def smdo_search(ex: Experiments, g: float) -> dict[str, Any]:
    """Grid search of the SMDO gains on the ideal plant; minimise the settled torque error."""
    from telerecon.remote import SMDO

    res = ex.runs[f"ideal/g={g:g},printed"].result
    cfg = res.config
    model = build_nominal(cfg)
    r = res.remote
    settled = r.t >= 2 * cfg.channel.delay
    rows = []
    for variant in VARIANTS:
        for l1, l3, l4 in itertools.product(*SMDO_GRID.values()):
            lam = [l1, l1, l3, l4, cfg.smdo.lambda5]
            est = SMDO(model, lam, cfg.smdo.k, variant, cfg.sim.dt, cfg.sim.qd0).step(r.q, r.qd)
            err = (r.tau - est.tau_hat)[settled]
            rel = np.sqrt(np.mean(err**2, axis=0) / np.mean(r.tau[settled] ** 2, axis=0))
            rows.append({"variant": variant, "lambda1": l1, "lambda2": l1, "lambda3": l3,
                         "lambda4": l4, "rel": float(rel.max())})
    rows.sort(key=lambda x: x["rel"])
    return {"best": rows[0], "evaluated": len(rows),
            "printed": max(res.metrics["smdo"]["tau_rel_rmse_settled"])}


def phi_bound(res: CaseResult) -> tuple[float, float]:
    """Assumption 2's phi, measured: |d/dt eta + k l5 eta| over t >= 2 s, (max, 99th pct).

    The maximum sits at t = 60 s, where the reference's ramp stops and the PD
    torque jumps by kd * 0.02 N m: there tau has no bounded derivative, which
    Assumption 2 needs, so the 99th percentile is the honest figure.
    """
    cfg = res.config
    eta = true_eta(res)
    deta = np.gradient(eta, cfg.sim.dt, axis=0)
    late = res.remote.t >= 2.0
    v = np.abs(deta + cfg.smdo.k * cfg.smdo.lambda5 * eta)[late]
    return float(v.max()), float(np.percentile(v, 99))


def fair_comparison(ex: Experiments) -> list[dict[str, Any]]:
    """Each method's best gain from the same budget, at each d and gravity setting."""
    out = []
    for g in GRAVITY:
        cases = []
        for d in FAIR_DELAYS:
            for kp in KP_BUDGET:
                ov = {**ex.base, "sim.gravity": g, "channel.delay": d, "local.Kp": kp,
                      "local.methods": ["proposed", "no_torque"]}
                cases.append(Case(f"d={d},Kp={kp}", ov, _cfg("ideal", ov)))
            for th in THETA_BUDGET:
                ov = {**ex.base, "sim.gravity": g, "channel.delay": d, "local.hgp_theta": th,
                      "local.methods": ["hgp"]}
                cases.append(Case(f"d={d},theta={th}", ov, _cfg("ideal", ov)))
        res = run_cases(cases, cache=ex.cache)
        for d in FAIR_DELAYS:
            for m in METHODS:
                gain = "hgp_theta" if m == "hgp" else "Kp"
                tried = [(r.config.local.__dict__[gain], r.metrics[m]["ise_q"]) for r in res
                         if r.config.channel.delay == d and m in r.metrics]
                conv = [(k, v) for k, v in tried if v is not None]
                best = min(conv, key=lambda kv: kv[1]) if conv else None
                out.append({"gravity": g, "delay": d, "method": m, "gain": gain,
                            "best_gain": best[0] if best else None,
                            "best_ise": best[1] if best else None,
                            "converged": len(conv), "tried": len(tried)})
    return out


def _cfg(preset: str, ov: dict[str, Any]) -> Config:
    return load_scenario(preset, ov).config


# ---------------------------------------------------------------------- figures


def _robust_ylim(ax, arrays: list[np.ndarray]) -> None:
    vals = np.concatenate([a[np.isfinite(a)].ravel() for a in arrays if a.size])
    if vals.size == 0:
        return
    lo, hi = np.percentile(vals, [0.5, 99.5])
    pad = 0.1 * (hi - lo or 1.0)
    ax.set_ylim(lo - pad, hi + pad)


def _grid_figure(path: Path, title: str, draw) -> None:
    """A 2 x 2 figure: columns gravity 9.81 | 0, rows SMDO reading printed | k_scaled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True)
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
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _colors():
    from telerecon.rrlog import E2_COLOR, SMDO_COLOR, method_color

    def c(x):
        return tuple(v / 255 for v in x)

    return c, method_color, SMDO_COLOR, E2_COLOR


def make_figures(ex: Experiments, out: Path, tuned: dict[float, dict[str, Any]]) -> list[str]:
    c, method_color, smdo_c, _ = _colors()
    files = []
    step = 20  # plot every 20th sample (50 Hz): the curves, not the file size

    def series(key, g, v):
        return ex.runs[f"{key}/g={g:g},{v}"].result

    def label_div(r, m):
        met = r.metrics[m]
        return f" (diverged at {met['diverged_at']:.1f} s)" if met["diverged"] else ""

    def fig2(ax, g, v):
        r = series("ideal", g, v)
        t = r.remote.t[::step]
        ys = []
        for j, ls in ((0, "-"), (1, "--")):
            ax.plot(t, r.remote.tau[::step, j], "k", ls=ls, lw=1, label=f"tau_{'ab'[j]}")
            ax.plot(t, r.remote.tau_hat[::step, j], color=c(smdo_c), ls=ls, lw=1,
                    label=f"tau_hat_{'ab'[j]}")
            ys += [r.remote.tau[::step, j], r.remote.tau_hat[::step, j]]
        ax.set_ylabel("N m")
        return ys

    def joint_fig(quantity):
        def draw(ax, g, v):
            r = series("ideal", g, v)
            t = r.remote.t[::step]
            true = r.remote.q if quantity == "x1" else r.remote.qd
            est = r.local.x1["proposed"] if quantity == "x1" else r.local.x2["proposed"]
            ys = []
            for j, ls in ((0, "-"), (1, "--")):
                nm = ("q" if quantity == "x1" else "qd") + f"_{'ab'[j]}"
                ax.plot(t, true[::step, j], "k", ls=ls, lw=1, label=nm)
                ax.plot(t, est[::step, j], color=c(method_color("proposed")), ls=ls, lw=1,
                        label=f"{quantity}_{'ab'[j]}" + (label_div(r, "proposed") if j == 0
                                                         else ""))
                ys += [true[::step, j], est[::step, j]]
            ax.set_ylabel("rad" if quantity == "x1" else "rad/s")
            return ys
        return draw

    situations = (("ideal", "ideal", (0.2, 0.2, 0.2)), ("disturbance", "disturbance",
                  (0.85, 0.33, 0.1)), ("uncertainty", "uncertainty", (0.3, 0.5, 0.8)))

    def fig5(ax, g, v):
        ys = []
        for key, name, col in situations:
            r = series(key, g, v)
            e2 = (true_eta(r) - r.remote.eta_hat)[::step]
            for j, ls in ((0, "-"), (1, "--")):
                ax.plot(r.remote.t[::step], e2[:, j], color=col, ls=ls, lw=0.8,
                        label=f"{name} e2_{'ab'[j]}")
                ys.append(e2[r.remote.t[::step] >= 1.0, j])
        return ys

    def err_fig(which):
        def draw(ax, g, v):
            ys = []
            for key, name, col in situations:
                r = series(key, g, v)
                est = r.local.x1["proposed"] if which == "eps1" else r.local.x2["proposed"]
                true = r.remote.q if which == "eps1" else r.remote.qd
                e = (true - est)[::step]
                for j, ls in ((0, "-"), (1, "--")):
                    ax.plot(r.remote.t[::step], e[:, j], color=col, ls=ls, lw=0.8,
                            label=f"{name} {which}_{'ab'[j]}"
                            + (label_div(r, "proposed") if j == 0 else ""))
                    ys.append(e[:, j])
            ax.set_ylabel("rad" if which == "eps1" else "rad/s")
            return ys
        return draw

    def fig8(ax, g, v):
        ys = []
        for d, col in ((1.0, (0.2, 0.6, 0.2)), (2.0, (0.2, 0.3, 0.8)), (3.0, (0.8, 0.2, 0.2))):
            r = ex.runs[f"delays/g={g:g},{v}[channel.delay={d}]"].result
            e = (r.remote.q - r.local.x1["proposed"])[::step]
            for j, ls in ((0, "-"), (1, "--")):
                ax.plot(r.remote.t[::step], e[:, j], color=col, ls=ls, lw=0.8,
                        label=f"d = {d:g} s eps1_{'ab'[j]}" + (label_div(r, "proposed")
                                                               if j == 0 else ""))
                ys.append(e[:, j])
        ax.set_ylabel("rad")
        return ys

    def fig9(ax, g, v):
        r = series("compare", g, v)
        ys = []
        for m in METHODS:
            e = (r.remote.q - r.local.x1[m])[::step]
            for j, ls in ((0, "-"), (1, "--")):
                ax.plot(r.remote.t[::step], e[:, j], color=c(method_color(m)), ls=ls, lw=0.8,
                        label=f"{m} eps1_{'ab'[j]}" + (label_div(r, m) if j == 0 else ""))
                ys.append(e[:, j])
        ax.set_ylabel("rad")
        return ys

    figs = [
        ("fig2_torque.png", "Fig. 2: input torque tau and its estimate tau_hat "
         "(ideal, d = 2 s)", fig2),
        ("fig3_angles.png", "Fig. 3: joint angles q and the reconstruction x1 (proposed, "
         "d = 2 s, Kp = 20)", joint_fig("x1")),
        ("fig4_velocities.png", "Fig. 4: joint velocities qd and the reconstruction x2",
         joint_fig("x2")),
        ("fig5_e2.png", "Fig. 5: torque-estimate error e2 = eta - eta_hat in three situations",
         fig5),
        ("fig6_eps1.png", "Fig. 6: angle error eps1 in three situations (proposed)",
         err_fig("eps1")),
        ("fig7_eps2.png", "Fig. 7: velocity error eps2 in three situations (proposed)",
         err_fig("eps2")),
        ("fig8_delays.png", "Fig. 8: angle error eps1 at d = 1, 2, 3 s (proposed, Kp = 20)",
         fig8),
        ("fig9_methods.png", "Fig. 9: angle error eps1 of the three methods (d = 1 s, Kp = 1)",
         fig9),
    ]
    for name, title, draw in figs:
        _grid_figure(out / name, title, draw)
        files.append(name)
    files.append(_tuned_figure(ex, out, tuned, step))
    return files


def _tuned_figure(ex: Experiments, out: Path, tuned: dict[float, dict[str, Any]],
                  step: int) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c, _, smdo_c, _ = _colors()
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), sharex=True)
    for ax, g in zip(axes, GRAVITY, strict=True):
        printed = ex.runs[f"ideal/g={g:g},printed"].result
        tr = ex.runs[f"ideal_tuned/g={g:g}"].result
        t = printed.remote.t[::step]
        ys = []
        for j, ls in ((0, "-"), (1, "--")):
            ax.plot(t, printed.remote.tau[::step, j], "k", ls=ls, lw=1, label=f"tau_{'ab'[j]}")
            ax.plot(t, printed.remote.tau_hat[::step, j], color=(0.7, 0.7, 0.7), ls=ls, lw=1,
                    label=f"tau_hat_{'ab'[j]} printed gains")
            ax.plot(t, tr.remote.tau_hat[::step, j], color=c(smdo_c), ls=ls, lw=1,
                    label=f"tau_hat_{'ab'[j]} tuned")
            ys += [printed.remote.tau[::step, j], tr.remote.tau_hat[::step, j]]
        _robust_ylim(ax, [y[t >= 1.0] for y in ys])
        b = tuned[g]["best"]
        ax.set_title(f"g = {g:g}: tuned {b['variant']} l1 = l2 = {b['lambda1']:g}, "
                     f"l3 = {b['lambda3']:g}, l4 = {b['lambda4']:g}", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("N m")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Fig. 2 with tuned SMDO gains (ideal, d = 2 s)", fontsize=11)
    fig.tight_layout()
    name = "fig2_tuned.png"
    with atomic_path(out / name) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return name


# ---------------------------------------------------------------------- the report


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def generate(out: str | os.PathLike = "docs", base: dict[str, Any] | None = None,
             command: str = "telerecon report") -> dict[str, Any]:
    """Run everything and write the report into ``out``; return the numbers."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ConfigError("the report needs matplotlib: pip install -e '.[report]'") from None
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ex = Experiments(dict(base or {}))
    for g, v in itertools.product(GRAVITY, VARIANTS):
        s = _setting(g, v)
        key = f"g={g:g},{v}"
        for preset in ("ideal", "disturbance", "uncertainty", "compare", "delays"):
            ov = dict(s)
            if preset in ("disturbance", "uncertainty"):
                ov["local.methods"] = ["proposed"]
            ex.run(f"{preset}/{key}", preset, ov)
    tuned = {}
    for g in GRAVITY:
        tuned[g] = smdo_search(ex, g)
        b = tuned[g]["best"]
        ov = {"sim.gravity": g, "smdo.variant": b["variant"],
              **{f"smdo.{k}": b[k] for k in ("lambda1", "lambda2", "lambda3", "lambda4")}}
        ex.run(f"ideal_tuned/g={g:g}", "ideal", ov)
        ex.run(f"compare_tuned/g={g:g}", "compare", ov)
        tuned[g]["phi"] = phi_bound(ex.runs[f"ideal/g={g:g},printed"].result)
    fair = fair_comparison(ex)
    files = make_figures(ex, out, tuned)
    elapsed = time.perf_counter() - t0
    numbers = _numbers(ex, tuned, fair)
    text = _markdown(ex, tuned, fair, files, elapsed, command, base or {})
    atomic_write_text(out / "REPRODUCTION.md", text)
    atomic_write_text(out / "reproduction.json", json.dumps(numbers, indent=1, sort_keys=True,
                                                  default=_json_default))
    return numbers


def _json_default(o):
    if isinstance(o, np.floating | np.integer):
        return o.item()
    raise TypeError(type(o))


def _numbers(ex: Experiments, tuned, fair) -> dict[str, Any]:
    runs = {name: {"preset": r.preset, "set": r.overrides, "metrics": r.result.metrics}
            for name, r in ex.runs.items()}
    return {"runs": runs, "tuned_smdo": {str(g): t for g, t in tuned.items()}, "fair": fair}


def _markdown(ex: Experiments, tuned, fair, files, elapsed: float, command: str,
              base: dict[str, Any]) -> str:
    import mujoco

    L: list[str] = []
    L.append("# Reproduction of Shen & Jin (2024), Section 4\n")
    L.append(f"Generated by `{command}` on {dt.date.today().isoformat()} in {elapsed:.0f} s "
             f"(mujoco {mujoco.__version__}, numpy {np.__version__}, Python "
             f"{platform.python_version()}, {platform.machine()}). Every number below comes "
             "from the presets in `scenarios/presets/` with the overrides named beside it; "
             "`reproduction.json` lists them all, and `telerecon run PRESET --set ... --json` "
             "gives each again.")
    if base:
        L.append(f"\n**Overrides applied to every run:** `{base}`.")
    L.append("\nTwo things the paper leaves open are swept here:\n")
    L.append("* **gravity**: `sim.gravity = 9.81`, the arm in a vertical plane as the "
             "paper writes it, or `0`, the same arm in a horizontal plane;")
    L.append("* **the SMDO's etahat equation**: `printed` (eq. 6) or `k_scaled` (k times "
             "eq. 6, the reading eq. 9 implies).\n")

    # headline
    L.append("## What holds and what does not\n")
    tally = {}
    for g, v in itertools.product(GRAVITY, VARIANTS):
        cl = claims(ex, g, v)
        tally[g, v] = sum(c["verdict"] == "reproduced" for c in cl), len(cl)
    L.append(_md_table(["setting", "claims reproduced"],
                       [[f"g = {g:g}, SMDO {v}", f"{a} of {n}"] for (g, v), (a, n)
                        in tally.items()]))
    best_setting = max(tally, key=lambda k: tally[k][0])
    L.append(f"\nThe setting that comes closest to the published results is **g = "
             f"{best_setting[0]:g}, SMDO {best_setting[1]}**. With gravity acting on the "
             "joints, the single-stage observers diverge at the paper's delays and gains; "
             "without it the paper's qualitative claims mostly hold, the torque estimate lags "
             "with the printed gains, and the comparison with the high-gain predictor depends "
             "on its gain, which the paper does not give.\n")

    # Table 1
    L.append("## Table 1: ISE of eps1 (d = 1 s, Kp = 1)\n")
    head = ["method", "paper", "%"]
    rows = []
    for g, v in itertools.product(GRAVITY, VARIANTS):
        head += [f"g={g:g} {v}", "%"]
    for m in METHODS:
        row = [LABELS[m], f"{PAPER_TABLE1[m]:.4f}",
               f"{100 * PAPER_TABLE1[m] / PAPER_TABLE1['hgp']:.0f} %"]
        for g, v in itertools.product(GRAVITY, VARIANTS):
            r = ex.runs[f"compare/g={g:g},{v}"].result
            val, ref = ise(r, m), ise(r, "hgp")
            row += [_status(r, m), f"{100 * val / ref:.0f} %" if val is not None and ref
                    else "-"]
        rows.append(row)
    L.append(_md_table(head, rows))
    L.append("\n% is relative to the high-gain predictor, as in the paper. Our predictor is "
             "the spec's single-stage predictor with theta = 0.3 (the paper prints neither "
             "the predictor nor its gain). Command: `telerecon run compare --set "
             "sim.gravity=G --set smdo.variant=V`.\n")

    # claims per setting
    L.append("## The claims, setting by setting\n")
    L.append("Verdicts follow the rule in each row, applied to the numbers beside it.\n")
    for g, v in itertools.product(GRAVITY, VARIANTS):
        L.append(f"### g = {g:g}, SMDO {v}\n")
        cl = claims(ex, g, v)
        L.append(_md_table(["figure", "paper's claim", "paper", "ours", "rule", "verdict",
                            "why, where we know"],
                           [[c["figure"], c["claim"], c["paper"], c["ours"], c["rule"],
                             f"**{c['verdict']}**", c["reason"]] for c in cl]))
        L.append("")

    # figures
    L.append("## Figures\n")
    L.append("Each figure is a 2 x 2 grid: columns g = 9.81 and g = 0, rows the printed and "
             "the k-scaled SMDO. Joint a is solid, joint b dashed. The y range is set by "
             "the 0.5-99.5 percentiles so a diverging trace does not flatten the rest.\n")
    for f in files:
        L.append(f"![{f}]({f})\n")

    # tuned gains
    L.append("## Tuned gains\n")
    L.append("With the printed gains the torque estimate lags (Fig. 2). A grid search over "
             f"l1 = l2 in {SMDO_GRID['lambda1']}, l3 in {SMDO_GRID['lambda3']}, l4 in "
             f"{SMDO_GRID['lambda4']} (l5 = 0.5, k = 0.1), for both readings "
             f"({tuned[GRAVITY[0]]['evaluated']} settings per gravity value), minimises the "
             "largest per-joint rms(tau - tau_hat)/rms(tau) over t >= 2d on the ideal run.\n")
    rows = []
    for g in GRAVITY:
        t = tuned[g]
        b = t["best"]
        ip = ex.runs[f"ideal/g={g:g},printed"].result
        it = ex.runs[f"ideal_tuned/g={g:g}"].result
        cp = ex.runs[f"compare/g={g:g},printed"].result
        ct = ex.runs[f"compare_tuned/g={g:g}"].result
        rows.append([f"{g:g}", f"{t['printed']:.3f}",
                     f"{b['variant']}: l1 = l2 = {b['lambda1']:g}, l3 = {b['lambda3']:g}, "
                     f"l4 = {b['lambda4']:g}", f"{b['rel']:.3f}",
                     f"{_status(ip, 'proposed')} / {_status(it, 'proposed')}",
                     f"{_status(cp, 'proposed')} / {_status(ct, 'proposed')}",
                     f"{t['phi'][1]:.3g} (max {t['phi'][0]:.3g})"])
    L.append(_md_table(["g", "torque error, printed gains", "best gains", "torque error, "
                        "tuned", "ideal proposed ISE printed / tuned",
                        "compare proposed ISE printed / tuned",
                        "measured phi, 99th percentile (max)"], rows))
    L.append(_theorem1_text(ex, tuned))

    # fair comparison
    L.append("## A fair comparison\n")
    L.append(f"Each method gets the same budget of {len(KP_BUDGET)} gains: Kp in "
             f"{KP_BUDGET} for the two predictive observers, theta in {THETA_BUDGET} for the "
             "high-gain predictor. All other settings are the ideal preset's, with the printed "
             "SMDO. Each cell gives the best ISE, its gain, and how many gains "
             "converged.\n")
    for g in GRAVITY:
        L.append(f"### g = {g:g}\n")
        rows = []
        for d in FAIR_DELAYS:
            row = [f"{d:g}"]
            for m in METHODS:
                f = next(x for x in fair if x["gravity"] == g and x["delay"] == d
                         and x["method"] == m)
                row.append("diverges at every gain" if f["best_ise"] is None else
                           f"{_fmt(f['best_ise'])} ({'theta' if m == 'hgp' else 'Kp'} = "
                           f"{f['best_gain']:g}; {f['converged']}/{f['tried']})")
            winners = [(next(x for x in fair if x["gravity"] == g and x["delay"] == d
                             and x["method"] == m)["best_ise"], m) for m in METHODS]
            winners = [w for w in winners if w[0] is not None]
            row.append(min(winners)[1] if winners else "none")
            rows.append(row)
        L.append(_md_table(["d (s)", *[LABELS[m] for m in METHODS], "best"], rows))
        L.append("")
    L.append(_theorem2_text(fair))
    L.append("## How this was made\n")
    L.append(f"* **Command:** `{command}`, which is `make report`.")
    L.append(f"* **Run time:** {elapsed:.0f} s on this machine.")
    L.append("* **Configs:** each run's preset and overrides are in `reproduction.json` "
             "under `runs`. `telerecon run PRESET --set KEY=VALUE ... --json` reproduces "
             "any of them.\n")
    return "\n".join(L)


def _theorem1_text(ex: Experiments, tuned: dict[float, dict[str, Any]]) -> str:
    """Theorem 1's gains against the measured phi, from the numbers.

    etahat can move no faster than l3 (printed reading) or k l3 (k_scaled) per
    second from its sgn term, and Assumption 2's phi bounds how fast eta moves:
    the super-twisting's usual sufficient condition asks the first to exceed
    the second.
    """
    cfg = ex.runs[f"ideal/g={GRAVITY[0]:g},printed"].result.config.smdo

    def rate(variant: str, l3: float) -> float:
        return l3 * (cfg.k if variant == "k_scaled" else 1.0)

    lines = ["\n**Theorem 1.** It asks l1 and l3 to be large relative to phi, Assumption 2's "
             "bound on |d/dt eta + k l5 eta|. We measure phi from the true eta of the ideal "
             "run for t >= 2 s. Its maximum sits at t = 60 s, where the reference's ramp "
             "stops and the PD torque jumps, so tau has no bounded derivative there, which "
             "Assumption 2 needs; the 99th percentile is the fairer figure. The sgn term "
             "lets etahat move at most l3 per second (printed reading) or k l3 (k_scaled), "
             "and the usual super-twisting condition asks that rate to exceed phi.\n"]
    for g in GRAVITY:
        phi = tuned[g]["phi"][1]
        b = tuned[g]["best"]
        lines.append(
            f"* **g = {g:g}:** phi = {phi:.3g}. The printed gains allow "
            f"{rate('printed', cfg.lambda3):g} (printed) or "
            f"{rate('k_scaled', cfg.lambda3):g} (k_scaled): "
            + ", ".join(f"{v} {'below' if rate(v, cfg.lambda3) < phi else 'above'} phi"
                        for v in VARIANTS)
            + f". The tuned gains ({b['variant']}, l3 = {b['lambda3']:g}) allow "
            f"{rate(b['variant'], b['lambda3']):.3g}. The settled torque error is "
            f"{tuned[g]['printed']:.3f} with the printed gains and {b['rel']:.3f} tuned.")
    lines.append("\nWhere phi is far above the printed rate (g = 9.81), the estimate cannot "
                 "follow eta, as the theorem predicts, and raising l3 past phi makes it track. "
                 "Where the printed rate already exceeds phi (g = 0), the lag comes from the "
                 "small l1, l2, and the residual is the sgn chatter against a torque of a few "
                 "mN m. The printed matrices Q, Omega3 and Omega4 lost their signs in "
                 "extraction, so we do not check their positive definiteness.\n")
    return "\n".join(lines)


def _theorem2_text(fair: list[dict[str, Any]]) -> str:
    """What the fair comparison says about Theorem 2's d < 2 kappa delta / (3 Kp^2)."""
    lines = ["**Theorem 2.** Its condition d < 2 kappa delta / (3 Kp^2) says the admissible "
             "delay shrinks with Kp squared, so the best Kp should fall as d grows. The "
             "constants cannot be computed from the paper. Here is what the fair "
             "comparison shows:\n"]
    for g in GRAVITY:
        for m in ("proposed", "no_torque"):
            cells = [next(x for x in fair if x["gravity"] == g and x["delay"] == d
                          and x["method"] == m) for d in FAIR_DELAYS]
            gains = [c["best_gain"] for c in cells]
            known = [k for k in gains if k is not None]
            if not known:
                verdict = "it diverges at every gain and delay tried"
            elif all(k == max(KP_BUDGET) for k in known):
                verdict = (f"the best Kp is the largest tried ({max(KP_BUDGET):g}) at every "
                           "delay where it converges, so in this range the bound is not what "
                           "limits the observer")
            elif all(a >= b for a, b in zip(known, known[1:], strict=False)):
                verdict = "the best Kp falls (or holds) as d grows, the direction the bound asks"
            else:
                verdict = "the best Kp shows no trend with d"
            shown = ", ".join(f"d = {d:g}: {'-' if k is None else f'{k:g}'}"
                              for d, k in zip(FAIR_DELAYS, gains, strict=True))
            lines.append(f"* **g = {g:g}, {LABELS[m]}** ({shown}): {verdict}.")
    for g in GRAVITY:
        pairs = []
        for d in FAIR_DELAYS:
            a, b = (next(x for x in fair if x["gravity"] == g and x["delay"] == d
                         and x["method"] == m)["best_ise"] for m in ("proposed", "no_torque"))
            if a is not None and b is not None:
                pairs.append(f"d = {d:g}: {100 * a / b:.0f} %")
        if pairs:
            lines.append(f"* **g = {g:g}, torque estimation at the best gains.** The proposed "
                         "observer's ISE as a share of the ISE without torque estimation is "
                         + "; ".join(pairs) + ". At Table 1's Kp = 1 the gap is much larger.")
    return "\n".join(lines) + "\n"
