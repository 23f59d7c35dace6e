"""The reproduction report: every figure and table of the paper's Section 4, beside ours.

``telerecon report [--out docs]`` (``make report``) runs every experiment
under both gravity settings (``sim.gravity`` 9.81 and 0) and both readings of
the SMDO's etahat equation, and writes

* ``REPRODUCTION.md``: each claim of the paper, our number, and a verdict,
  with the naive baselines (hold, extrapolate, extrapolate2) beside the
  paper's methods in Table 1, the figures and the fair comparison;
* ``fig2_torque.png`` ... ``fig9_methods.png``: the paper's figures, each a
  2 x 2 grid (columns: gravity; rows: SMDO reading);
* ``fig2_tuned.png``: the torque estimate with gains found by a search;
* ``reproduction.json``: every number the report quotes, with the config
  overrides that produced it, so ``telerecon run --json`` can check it.

This module is the machinery: running the experiments, computing numbers,
the claims' rules (small pure functions, numbers in, verdict out), figures,
files.  What runs and every sentence that states a result live in
:mod:`telerecon.scenarios.report_plan`, as templates filled with computed
numbers, so the text can only say what the numbers say.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import os
import platform
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from telerecon.config import Config, ConfigError, load_scenario
from telerecon.engine import Case, CaseResult, RemoteCache, run_cases
from telerecon.files import atomic_path, atomic_write_text
from telerecon.local.registry import BASELINES, PAPER
from telerecon.robot import MujocoModel, compile_model, load_spec
from telerecon.robot.nominal import build_nominal
from telerecon.scenarios import report_plan as plan
from telerecon.scenarios.report_plan import (
    CELLS,
    CLAIMS,
    FAIR_DELAYS,
    FIG8_DELAYS,
    GRAVITY,
    KP_BUDGET,
    LABELS,
    PAPER_TABLE1,
    SITUATIONS,
    SMDO_GRID,
    TEXT,
    THETA_BUDGET,
    THRESHOLDS,
    VARIANTS,
)

METHODS = PAPER
REPRODUCED, PARTLY, NOT_REPRODUCED = "reproduced", "partly", "not reproduced"

Setting = tuple[float, str]  # (sim.gravity, smdo.variant)


# ---------------------------------------------------------------------- experiments


@dataclass(frozen=True)
class Exp:
    """The id of one run: a preset at one setting.

    ``delay`` names one case of a preset that sweeps ``channel.delay`` (the
    delays preset); ``tuned`` runs with the searched SMDO gains, whose reading
    the search chose, so there ``variant`` is None.
    """

    preset: str
    gravity: float
    variant: str | None = None
    delay: float | None = None
    tuned: bool = False


def run_name(e: Exp) -> str:
    """The run's name in ``reproduction.json`` (the names earlier reports used)."""
    head = (f"{e.preset}_tuned/g={e.gravity:g}" if e.tuned
            else f"{e.preset}/g={e.gravity:g},{e.variant}")
    return head if e.delay is None else f"{head}[channel.delay={e.delay}]"


def setting_name(s: Setting) -> str:
    return f"g={s[0]:g},{s[1]}"


@dataclass
class Run:
    """One experiment at one setting: its overrides (on a preset) and result."""

    preset: str
    overrides: dict[str, Any]
    result: CaseResult


class Experiments:
    """Runs presets with overrides, sharing plant trajectories through one cache."""

    def __init__(self, base: dict[str, Any], cache: RemoteCache | None = None) -> None:
        self.base = base
        # every plant of the report, ~15 MB each
        self.cache = cache if cache is not None else RemoteCache(keep=32)
        self.runs: dict[Exp, Run] = {}

    def run(self, exp: Exp, overrides: dict[str, Any]) -> list[CaseResult]:
        """Run ``exp`` (every case of its preset) with ``overrides``; the base wins."""
        ov = {**overrides, **self.base}
        sc = load_scenario(exp.preset, ov)
        res = run_cases([Case(label, o, cfg) for label, o, cfg in sc.expand()],
                        cache=self.cache)
        for r in res:
            case = dict(r.overrides)
            delay = case.pop("channel.delay", None)
            if case:  # an Exp can name a delay case, nothing else
                raise ValueError(f"preset {exp.preset!r} sweeps {sorted(case)}")
            key = exp if delay is None else replace(exp, delay=delay)
            self.runs[key] = Run(exp.preset, {**ov, **r.overrides}, r)
        return res

    def result(self, exp: Exp) -> CaseResult:
        return self.runs[exp].result


def run_setting(ex: Experiments, g: float, v: str) -> None:
    """Every preset of the plan at one setting."""
    for preset in plan.SETTING_PRESETS:
        ov: dict[str, Any] = {"sim.gravity": g, "smdo.variant": v,
                              "local.methods": list(plan.SETTING_METHODS[preset])}
        ex.run(Exp(preset, g, v), ov)


# ---------------------------------------------------------------------- numbers


def true_eta(res: CaseResult) -> np.ndarray:
    """eta = k^-1 M^-1(q) tau of the true plant, at every sample."""
    cfg = res.config
    plant = MujocoModel(compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt))
    M = plant.mass_matrix_batch(res.remote.q)
    return np.linalg.solve(M, res.remote.tau[..., None])[..., 0] / cfg.smdo.k


def e2_rms(res: CaseResult) -> float:
    """RMS over joints of e2 = eta - etahat for t >= 2d (the settled part); NaN if T < 2d."""
    settled = res.remote.t >= 2 * res.config.channel.delay
    if not settled.any():
        return float("nan")  # nothing has settled: no number, and no warning about it
    e2 = true_eta(res)[settled] - res.remote.eta_hat[settled]
    return float(np.sqrt(np.mean(e2**2)))


def peak_time(res: CaseResult, method: str) -> float | None:
    """When ``peak_q_err`` (max |q - x1| over joints for t >= 2d) is reached; None if diverged."""
    m = res.metrics[method]
    if m["diverged"] or m["peak_q_err"] is None:
        return None
    t = res.remote.t
    # the same start index as telerecon.metrics.method_metrics
    settle = int(np.searchsorted(t, 2.0 * res.config.channel.delay - 1e-9 * res.config.sim.dt))
    e = np.abs(res.remote.q - res.local.x1[method])[settle:].max(axis=1)
    return float(t[settle + int(np.argmax(e))])


def sgn_rate(variant: str, lambda3: float, k: float) -> float:
    """How fast the sgn term can move etahat: l3 (printed reading) or k l3 (k_scaled)."""
    return lambda3 * (k if variant == "k_scaled" else 1.0)


def _methods(res: CaseResult) -> dict[str, dict[str, Any]]:
    return {m: res.metrics[m] for m in METHODS if m in res.metrics}


def _baselines(res: CaseResult) -> dict[str, dict[str, Any]]:
    return {m: res.metrics[m] for m in BASELINES if m in res.metrics}


def motion_numbers(res: CaseResult) -> dict[str, Any]:
    """What sets a constant-velocity extrapolation's error, for t >= 2d.

    Extrapolating q over an age a at constant velocity errs by the integral of
    (t - s) qdd(s) over the last a seconds, at most a^2/2 max|qdd|; so the
    rms acceleration of the arm (rad/s^2, qdd from the sampled qd), against
    each method's rms angle error (rad) over the same span.
    """
    t, q = res.remote.t, res.remote.q
    settled = t >= 2 * res.config.channel.delay
    if not settled.any():
        return {"acc_rms": None, "rms_e1": {}}
    qdd = np.gradient(res.remote.qd, res.config.sim.dt, axis=0)[settled]
    rms = {m: float(np.sqrt(np.mean((q - x)[settled] ** 2))) for m, x in res.local.x1.items()
           if not res.metrics[m]["diverged"]}
    return {"acc_rms": float(np.sqrt(np.mean(qdd**2))), "rms_e1": rms}


def setting_numbers(ex: Experiments, g: float, v: str) -> dict[str, Any]:
    """Every number the claims and the text use at one setting, from its runs and configs."""
    def at(preset: str, **kw: Any) -> CaseResult:
        return ex.result(Exp(preset, g, v, **kw))

    ideal, comp = at("ideal"), at("compare")
    cfg, ccfg = ideal.config, comp.config
    settled = ideal.metrics["smdo"]["tau_rel_rmse_settled"]
    ref = cfg.reference
    return {
        "gravity": g, "variant": v,
        "tau_rel": max(settled) if settled and None not in settled else None,
        "ideal": _methods(ideal), "peak_at": peak_time(ideal, "proposed"),
        "ideal_delay": cfg.channel.delay, "ideal_Kp": cfg.local.Kp,
        "theta": cfg.local.hgp_theta,
        "smdo": {"lambda1": cfg.smdo.lambda1, "lambda3": cfg.smdo.lambda3,
                 "lambda5": cfg.smdo.lambda5, "k": cfg.smdo.k},
        "ramp_end": ref.ramp_end if ref.kind == "paper" else None, "dt": cfg.sim.dt,
        "e2": {s: e2_rms(at(s)) for s in SITUATIONS},
        "situations": {s: at(s).metrics["proposed"] for s in SITUATIONS},
        "delays": {d: at("delays", delay=d).metrics["proposed"] for d in FIG8_DELAYS},
        "compare": _methods(comp), "compare_delay": ccfg.channel.delay,
        "compare_Kp": ccfg.local.Kp, "compare_theta": ccfg.local.hgp_theta,
        "baselines": {"compare": _baselines(comp), "ideal": _baselines(ideal)},
        "motion": motion_numbers(comp),
    }


def _fmt(v: float | None, nd: int = 4) -> str:
    if v is None:
        return "diverged"
    if v == 0 or 1e-3 <= abs(v) < 1e4:
        return f"{v:.{nd}g}"
    return f"{v:.3e}"


def _status(m: dict[str, Any]) -> str:
    """One method's metrics as the tables show them: its ISE, or when it diverged."""
    return f"diverged at {m['diverged_at']:.1f} s" if m["diverged"] else _fmt(m["ise_q"])


def ise_ratio(a: float | None, b: float | None) -> float | None:
    """a / b, or None when either diverged."""
    return a / b if a is not None and b is not None and b != 0 else None


# ---------------------------------------------------------------------- rules
# Each rule: numbers in, verdict out; a diverged method's number is None.


def verdict(ok: bool, partly: bool = False) -> str:
    return REPRODUCED if ok else (PARTLY if partly else NOT_REPRODUCED)


def rule_torque(rel: float | None, ok: float = THRESHOLDS["tau_ok"],
                partly: float = THRESHOLDS["tau_partly"]) -> str:
    """Fig. 2: the settled relative torque error is small."""
    return NOT_REPRODUCED if rel is None else verdict(rel < ok, rel < partly)


def rule_tracking(peak: float | None, diverged: bool,
                  ok: float = THRESHOLDS["peak_ok"]) -> str:
    """Figs. 3-4: converges with a small peak |e1| after 2d; converging alone is partly."""
    return verdict(not diverged and peak is not None and peak < ok, not diverged)


def rule_e2(ideal: float, disturbance: float, uncertainty: float) -> str:
    """Fig. 5: the disturbance raises rms e2 more than the model uncertainty does."""
    return verdict(disturbance - ideal > uncertainty - ideal)


def rule_robust(ideal: float | None, disturbance: float | None, uncertainty: float | None,
                factor: float = THRESHOLDS["ise_factor"]) -> str:
    """Figs. 6-7: both perturbed runs converge within ``factor`` x the ideal ISE."""
    conv = ideal is not None and disturbance is not None and uncertainty is not None
    return verdict(conv and max(disturbance, uncertainty) <= factor * ideal, conv)


def rule_delays(ises: Sequence[float | None]) -> str:
    """Fig. 8: every delay converges and the ISE increases strictly with d."""
    conv = all(v is not None for v in ises)
    return verdict(conv and all(a < b for a, b in itertools.pairwise(ises)))


def rule_hgp_fails(hgp_diverged: bool, proposed_diverged: bool) -> str:
    """Sec. 4: the high-gain predictor diverges and the proposed observer does not."""
    return verdict(hgp_diverged and not proposed_diverged)


def rule_torque_helps(proposed: float | None, no_torque: float | None) -> str:
    """Table 1: the proposed ISE is below the one without torque estimation."""
    return verdict(proposed is not None and no_torque is not None and proposed < no_torque)


def rule_ratio(ratio: float | None, lo: float = THRESHOLDS["ratio_lo"],
               hi: float = THRESHOLDS["ratio_hi"]) -> str:
    """Table 1: proposed / hgp ISE within [lo, hi]; below 1 is partly."""
    return verdict(ratio is not None and lo <= ratio <= hi, ratio is not None and ratio < 1)


def rule_absolute(ise: float | None, paper: float = PAPER_TABLE1["proposed"],
                  ok: float = THRESHOLDS["abs_ok"],
                  partly: float = THRESHOLDS["abs_partly"]) -> str:
    """Table 1: the proposed ISE within ``ok`` (relative) of the paper's; within a factor partly."""
    if ise is None:
        return NOT_REPRODUCED
    r = ise / paper
    return verdict(abs(r - 1) <= ok, 1 / partly <= r <= partly)


def rule_beats_baselines(proposed: float | None,
                         baselines: Mapping[str, float | None]) -> str:
    """The proposed ISE is below every naive baseline's (a diverged one, None, is beaten);
    below the hold's, what no observer at all shows, is partly."""
    if proposed is None or not baselines:
        return NOT_REPRODUCED
    beaten = {m: b is None or proposed < b for m, b in baselines.items()}
    return verdict(all(beaten.values()), beaten.get("hold", False))


def best_baseline(baselines: Mapping[str, dict[str, Any]]) -> tuple[str, float] | None:
    """The converged baseline of lowest ISE, and its ISE; None if all diverged."""
    conv = [(m["ise_q"], k) for k, m in baselines.items() if m["ise_q"] is not None]
    return (min(conv)[1], min(conv)[0]) if conv else None


def fair_wins(fair: Sequence[dict[str, Any]], g: float) -> tuple[list[float], list[float]]:
    """The delays of the fair comparison where the proposed observer at its best Kp beats
    every baseline, and those where it does not."""
    won, lost = [], []
    for d in FAIR_DELAYS:
        p = _fair_cell(fair, g, d, "proposed")
        bl = {m: _fair_cell(fair, g, d, m) for m in BASELINES}
        if p is None or any(b is None for b in bl.values()):
            continue
        ok = rule_beats_baselines(p["best_ise"], {m: b["best_ise"] for m, b in bl.items()})
        (won if ok == REPRODUCED else lost).append(d)
    return won, lost


def fair_sentence(won: Sequence[float], lost: Sequence[float]) -> str:
    """Where the proposed observer at its best Kp beats every baseline, in words."""
    def ds(x: Sequence[float]) -> str:
        return _and([f"d = {d:g} s" for d in x])
    if not won:
        return TEXT["fair_lost_all"].format(lost=ds(lost))
    if not lost:
        return TEXT["fair_won_all"].format(won=ds(won))
    return TEXT["fair_won_some"].format(won=ds(won), lost=ds(lost))


# ---------------------------------------------------------------------- claims


def _rule_text(key: str) -> str:
    th = THRESHOLDS
    return CLAIMS[key]["rule"].format(**th, ratio_lo_pct=100 * th["ratio_lo"],
                                      ratio_hi_pct=100 * th["ratio_hi"],
                                      abs_ok_pct=100 * th["abs_ok"])


def _diverged(metrics: dict[str, dict[str, Any]], names: Sequence[str]) -> list[str]:
    """'<name> diverged at t = X s' for each of ``names`` whose run diverged."""
    return [CELLS["method_div"].format(method=n, t=metrics[n]["diverged_at"])
            for n in names if metrics[n]["diverged"]]


def _fair_cell(fair: Sequence[dict[str, Any]], g: float, d: float,
               m: str) -> dict[str, Any] | None:
    return next((x for x in fair if x["gravity"] == g and x["delay"] == d
                 and x["method"] == m), None)


def claims(s: dict[str, Any], tuned: dict[str, Any] | None = None,
           fair: Sequence[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The paper's claims at one setting (``setting_numbers``), with our numbers and verdicts.

    ``tuned`` (this gravity's gain search, with phi) and ``fair`` (the fair
    comparison) only add facts to the "why" of a claim short of reproduced.
    """
    out = []

    def add(key: str, ours: str, v: str, why: list[str]) -> None:
        out.append({"id": key, **CLAIMS[key], "rule": _rule_text(key), "ours": ours,
                    "verdict": v, "reason": "; ".join(why) if v != REPRODUCED else ""})

    th = THRESHOLDS
    rel = s["tau_rel"]
    v = rule_torque(rel)
    why = []
    if rel is not None and v != REPRODUCED:
        why.append(CELLS["fig2_lag"].format(rel=rel, ok=th["tau_ok"]))
        if tuned is not None:
            rate = sgn_rate(s["variant"], s["smdo"]["lambda3"], s["smdo"]["k"])
            if rate < tuned["phi"][1]:
                why.append(CELLS["fig2_rate"].format(rate=rate, phi=tuned["phi"][1]))
            if tuned["best"]["rel"] < rel:
                why.append(CELLS["fig2_tuned"].format(tuned=tuned["best"]["rel"]))
    add("fig2", CELLS["fig2_ours"].format(rel="-" if rel is None else f"{rel:.3f}"), v, why)

    p = s["ideal"]["proposed"]
    v = rule_tracking(p["peak_q_err"], p["diverged"])
    if p["diverged"]:
        ours = CELLS["diverged_at"].format(t=p["diverged_at"])
        why = [ours]
    else:
        peak = p["peak_q_err"]
        ours = CELLS["fig3_4_ours"].format(ise=_fmt(p["ise_q"]),
                                           peak="-" if peak is None else f"{peak:.3f}")
        why = ([CELLS["fig3_4_peak"].format(peak=peak, t=s["peak_at"], ok=th["peak_ok"])]
               if peak is not None and s["peak_at"] is not None else [])
    add("fig3_4", ours, v, why)

    e = s["e2"]
    add("fig5", CELLS["fig5_ours"].format(**e), rule_e2(e["ideal"], e["disturbance"],
                                                       e["uncertainty"]),
        [CELLS["fig5_why"].format(dd=e["disturbance"] - e["ideal"],
                                  du=e["uncertainty"] - e["ideal"])])

    sit = s["situations"]
    i = {k: sit[k]["ise_q"] for k in SITUATIONS}
    v = rule_robust(i["ideal"], i["disturbance"], i["uncertainty"])
    why = [CELLS["fig6_7_div"].format(situation=k, t=sit[k]["diverged_at"])
           for k in SITUATIONS if sit[k]["diverged"]]
    if not why and i["ideal"]:
        why = [CELLS["fig6_7_worse"].format(
            factor=max(i["disturbance"], i["uncertainty"]) / i["ideal"])]
    add("fig6_7", CELLS["fig6_7_ours"].format(**{k: _fmt(x) for k, x in i.items()}), v, why)

    dl = s["delays"]
    isd = [dl[d]["ise_q"] for d in FIG8_DELAYS]
    why = [CELLS["fig8_div"].format(d=d, t=dl[d]["diverged_at"])
           for d in FIG8_DELAYS if dl[d]["diverged"]]
    if not why:
        why = [CELLS["fig8_order"].format(a=a, b=b)
               for (a, x), (b, y) in itertools.pairwise(zip(FIG8_DELAYS, isd, strict=True))
               if not x < y][:1]
    add("fig8", CELLS["fig8_ours"].format(ises=", ".join(_fmt(x) for x in isd)),
        rule_delays(isd), why)

    h, pr = s["ideal"]["hgp"], s["ideal"]["proposed"]
    why = [] if h["diverged"] else [CELLS["sec4_hgp_conv"].format(theta=s["theta"])]
    why += _diverged(s["ideal"], ("hgp", "proposed"))
    add("sec4_hgp", CELLS["sec4_ours"].format(theta=s["theta"], hgp=_status(h),
                                              proposed=_status(pr)),
        rule_hgp_fails(h["diverged"], pr["diverged"]), why)

    c = s["compare"]
    ip, inn, ih = (c[m]["ise_q"] for m in METHODS)
    v = rule_torque_helps(ip, inn)
    share = ise_ratio(ip, inn)
    ours = (CELLS["torque_ours_pct"].format(proposed=_fmt(ip), no_torque=_fmt(inn),
                                            pct=100 * share) if v == REPRODUCED else
            CELLS["torque_ours"].format(proposed=_fmt(ip), no_torque=_fmt(inn)))
    why = _diverged(c, ("proposed", "no_torque"))
    if not why and share is not None:
        why = [CELLS["torque_share"].format(pct=100 * share)]
    add("table1_torque", ours, v, why)

    ratio = ise_ratio(ip, ih)
    if ratio is None:
        ours = CELLS["ratio_ours_div"].format(proposed=_fmt(ip), hgp=_fmt(ih))
        why = _diverged(c, ("proposed", "hgp"))
    else:
        ours = CELLS["ratio_ours"].format(pct=100 * ratio)
        why = [CELLS["ratio_theta"].format(theta=s["compare_theta"])]
        # the fair comparison ran the printed reading only
        if fair is not None and s["variant"] == "printed":
            fp, fh = (_fair_cell(fair, s["gravity"], s["compare_delay"], m)
                      for m in ("proposed", "hgp"))
            if fp and fh and fp["best_ise"] is not None and fh["best_ise"] is not None:
                why.append(CELLS["ratio_fair"].format(
                    d=s["compare_delay"], kp=fp["best_gain"], th=fh["best_gain"],
                    pct=100 * fp["best_ise"] / fh["best_ise"]))
    add("table1_ratio", ours, rule_ratio(ratio), why)

    why = (_diverged(c, ("proposed",)) if ip is None else
           [CELLS["abs_factor"].format(factor=ip / PAPER_TABLE1["proposed"])])
    add("table1_abs", _fmt(ip), rule_absolute(ip), why)

    bl = s["baselines"]["compare"]
    ours = CELLS["baselines_ours"].format(proposed=_status(c["proposed"]), items=", ".join(
        CELLS["baseline_item"].format(method=m, status=_status(x)) for m, x in bl.items()))
    why = _diverged(c, ("proposed",))
    best = best_baseline(bl)
    if ip is not None and best is not None and best[1] < ip:
        why.append(CELLS["baselines_best"].format(method=best[0], pct=100 * best[1] / ip,
                                                  factor=ip / best[1]))
    bi, pi = best_baseline(s["baselines"]["ideal"]), s["ideal"]["proposed"]
    if bi is not None:
        why.append(CELLS["baselines_ideal"].format(d=s["ideal_delay"], Kp=s["ideal_Kp"],
                                                   proposed=_status(pi), method=bi[0],
                                                   best=_fmt(bi[1])))
    if fair is not None and s["variant"] == "printed":  # the fair comparison's reading
        won, lost = fair_wins(fair, s["gravity"])
        if won or lost:
            why.append(CELLS["baselines_fair"].format(text=fair_sentence(won, lost)))
    add("table1_baselines", ours, rule_beats_baselines(ip, {m: x["ise_q"]
                                                            for m, x in bl.items()}), why)
    return out


def tally(claim_sets: dict[Setting, list[dict[str, Any]]]) -> dict[Setting, tuple[int, int, int]]:
    """(reproduced, partly, total) per setting."""
    return {k: (sum(c["verdict"] == REPRODUCED for c in cl),
                sum(c["verdict"] == PARTLY for c in cl), len(cl))
            for k, cl in claim_sets.items()}


# ---------------------------------------------------------------------- searches


def smdo_search(ex: Experiments, g: float) -> dict[str, Any]:
    """Grid search of the SMDO gains on the ideal plant; minimise the settled torque error."""
    from telerecon.remote import SMDO

    res = ex.result(Exp("ideal", g, "printed"))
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


def phi_stats(res: CaseResult) -> tuple[float, float, float]:
    """Assumption 2's phi, measured: |d/dt eta + k l5 eta| for t >= 2 s (max, 99th pct, t of max).

    A jump of tau (no bounded derivative, which Assumption 2 needs) sets the
    maximum but not the 99th percentile, so the report gives both.
    """
    cfg = res.config
    eta = true_eta(res)
    deta = np.gradient(eta, cfg.sim.dt, axis=0)
    late = res.remote.t >= 2.0
    v = np.abs(deta + cfg.smdo.k * cfg.smdo.lambda5 * eta)[late]
    t = res.remote.t[late]
    return float(v.max()), float(np.percentile(v, 99)), float(t[np.argmax(v.max(axis=1))])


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
            # the baselines have no gain: one run each, the same plant
            ov = {**ex.base, "sim.gravity": g, "channel.delay": d,
                  "local.methods": list(BASELINES)}
            cases.append(Case(f"d={d},baselines", ov, _cfg("ideal", ov)))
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
            for m in BASELINES:
                r = next(r for r in res if r.config.channel.delay == d and m in r.metrics)
                ise = r.metrics[m]["ise_q"]
                out.append({"gravity": g, "delay": d, "method": m, "gain": None,
                            "best_gain": None, "best_ise": ise, "converged": int(ise is not None),
                            "tried": 1})
    return out


def speed_comparison(ex: Experiments) -> list[dict[str, Any]]:
    """Every method of Table 1 and every baseline against a faster reference (omega_b)."""
    out = []
    for g in GRAVITY:
        cases = []
        for w in plan.SPEED_OMEGAS:
            ov = {**ex.base, "sim.gravity": g, "reference.omega_b": w,
                  "local.methods": [*METHODS, *BASELINES]}
            cases.append(Case(f"omega_b={w}", ov, _cfg("compare", ov)))
        for w, r in zip(plan.SPEED_OMEGAS, run_cases(cases, cache=ex.cache), strict=True):
            for m in (*METHODS, *BASELINES):
                met = r.metrics[m]
                out.append({"gravity": g, "omega_b": w, "method": m, "ise_q": met["ise_q"],
                            "diverged_at": met["diverged_at"], "diverged": met["diverged"],
                            "delay": r.config.channel.delay, "Kp": r.config.local.Kp})
    return out


def _cfg(preset: str, ov: dict[str, Any]) -> Config:
    return load_scenario(preset, ov).config


@dataclass
class Results:
    """Everything the report computed: the runs, the numbers per setting, claims, searches."""

    ex: Experiments
    settings: dict[Setting, dict[str, Any]]
    claims: dict[Setting, list[dict[str, Any]]]
    tuned: dict[float, dict[str, Any]]
    tuned_runs: dict[float, dict[str, dict[str, Any]]]  # proposed's metrics, per preset
    phi_at: dict[float, float]
    fair: list[dict[str, Any]]
    speed: list[dict[str, Any]]


def compute(base: dict[str, Any] | None = None) -> Results:
    """Run every experiment of the plan and derive the numbers and claims; write nothing."""
    ex = Experiments(dict(base or {}))
    keys = list(itertools.product(GRAVITY, VARIANTS))
    for g, v in keys:
        run_setting(ex, g, v)
    tuned, tuned_runs, phi_at = {}, {}, {}
    for g in GRAVITY:
        tuned[g] = smdo_search(ex, g)
        b = tuned[g]["best"]
        ov = {"sim.gravity": g, "smdo.variant": b["variant"],
              **{f"smdo.{k}": b[k] for k in ("lambda1", "lambda2", "lambda3", "lambda4")}}
        for preset in plan.TUNED_PRESETS:
            ex.run(Exp(preset, g, tuned=True), ov)
        phi_max, phi_99, phi_at[g] = phi_stats(ex.result(Exp("ideal", g, "printed")))
        tuned[g]["phi"] = (phi_max, phi_99)
        tuned_runs[g] = {p: ex.result(Exp(p, g, tuned=True)).metrics["proposed"]
                         for p in plan.TUNED_PRESETS}
    fair = fair_comparison(ex)
    speed = speed_comparison(ex)
    settings = {k: setting_numbers(ex, *k) for k in keys}
    # once per setting: the tally, the tables and the JSON all read these
    claim_sets = {k: claims(settings[k], tuned[k[0]], fair) for k in keys}
    return Results(ex, settings, claim_sets, tuned, tuned_runs, phi_at, fair, speed)


# ---------------------------------------------------------------------- figures


def _robust_ylim(ax, arrays: list[np.ndarray]) -> None:
    vals = np.concatenate([a[np.isfinite(a)].ravel() for a in arrays if a.size])
    if vals.size == 0:
        return
    lo, hi = np.percentile(vals, [0.5, 99.5])
    pad = 0.1 * (hi - lo or 1.0)
    ax.set_ylim(lo - pad, hi + pad)


def _save(fig, path: Path) -> None:
    # a bare Figure renders with Agg on savefig: no backend is selected for the process
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def _grid_figure(path: Path, title: str, draw: Callable[[Any, float, str], list]) -> None:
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
    _save(fig, path)


def _figure_values(ex: Experiments) -> dict[str, Any]:
    """The settings the figure titles quote, from the configs that ran."""
    ic = ex.result(Exp("ideal", GRAVITY[0], VARIANTS[0])).config
    cc = ex.result(Exp("compare", GRAVITY[0], VARIANTS[0])).config
    return {"d": ic.channel.delay, "Kp": ic.local.Kp, "compare_d": cc.channel.delay,
            "compare_Kp": cc.local.Kp, "delays": ", ".join(f"{d:g}" for d in FIG8_DELAYS),
            "baseline": plan.FIG_BASELINE}


def _rgb(x: tuple[int, int, int]) -> tuple[float, ...]:
    return tuple(v / 255 for v in x)


def make_figures(ex: Experiments, out: Path, tuned: dict[float, dict[str, Any]]) -> list[str]:
    from telerecon.palette import SMDO_COLOR, method_color

    c = _rgb
    files = []
    step = 20  # plot every 20th sample (50 Hz): the curves, not the file size

    def series(preset: str, g: float, v: str) -> CaseResult:
        return ex.result(Exp(preset, g, v))

    def label_div(r, m):
        met = r.metrics[m]
        return f" (diverged at {met['diverged_at']:.1f} s)" if met["diverged"] else ""

    def fig2(ax, g, v):
        r = series("ideal", g, v)
        t = r.remote.t[::step]
        ys = []
        for j, ls in ((0, "-"), (1, "--")):
            ax.plot(t, r.remote.tau[::step, j], "k", ls=ls, lw=1, label=f"tau_{'ab'[j]}")
            ax.plot(t, r.remote.tau_hat[::step, j], color=c(SMDO_COLOR), ls=ls, lw=1,
                    label=f"tau_hat_{'ab'[j]}")
            ys += [r.remote.tau[::step, j], r.remote.tau_hat[::step, j]]
        ax.set_ylabel("N m")
        return ys

    def joint_fig(quantity):
        def draw(ax, g, v):
            r = series("ideal", g, v)
            t = r.remote.t[::step]
            true = r.remote.q if quantity == "x1" else r.remote.qd
            ys = []
            for j, ls in ((0, "-"), (1, "--")):
                nm = ("q" if quantity == "x1" else "qd") + f"_{'ab'[j]}"
                ax.plot(t, true[::step, j], "k", ls=ls, lw=1, label=nm)
                ys.append(true[::step, j])
                for m in ("proposed", *BASELINES):
                    if m not in r.local.x1:
                        continue
                    est = r.local.x1[m] if quantity == "x1" else r.local.x2[m]
                    ax.plot(t, est[::step, j], color=c(method_color(m)), ls=ls,
                            lw=1 if m == "proposed" else 0.7,
                            label=f"{m} {quantity}_{'ab'[j]}" + (label_div(r, m) if j == 0
                                                                 else ""))
                    ys.append(est[::step, j])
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
            bl = plan.FIG_BASELINE
            for key, name, col in situations:
                r = series(key, g, v)
                true = r.remote.q if which == "eps1" else r.remote.qd
                for m, style in (("proposed", ("-", "--")), (bl, (":", ":"))):
                    if m not in r.local.x1:
                        continue
                    est = r.local.x1[m] if which == "eps1" else r.local.x2[m]
                    e = (true - est)[::step]
                    for j, ls in zip((0, 1), style, strict=True):
                        who = name if m == "proposed" else f"{name} {m}"
                        ax.plot(r.remote.t[::step], e[:, j], color=col, ls=ls,
                                lw=0.8 if m == "proposed" else 0.6,
                                label=f"{who} {which}_{'ab'[j]}"
                                + (label_div(r, m) if j == 0 else ""))
                        ys.append(e[:, j])
            ax.set_ylabel("rad" if which == "eps1" else "rad/s")
            return ys
        return draw

    def fig8(ax, g, v):
        ys = []
        for d, col in zip(FIG8_DELAYS, ((0.2, 0.6, 0.2), (0.2, 0.3, 0.8), (0.8, 0.2, 0.2)),
                          strict=True):
            r = ex.result(Exp("delays", g, v, delay=d))
            for m, style in (("proposed", ("-", "--")), (plan.FIG_BASELINE, (":", ":"))):
                if m not in r.local.x1:
                    continue
                e = (r.remote.q - r.local.x1[m])[::step]
                for j, ls in zip((0, 1), style, strict=True):
                    who = f"d = {d:g} s" + ("" if m == "proposed" else f" {m}")
                    ax.plot(r.remote.t[::step], e[:, j], color=col, ls=ls,
                            lw=0.8 if m == "proposed" else 0.6,
                            label=f"{who} eps1_{'ab'[j]}" + (label_div(r, m) if j == 0
                                                             else ""))
                    ys.append(e[:, j])
        ax.set_ylabel("rad")
        return ys

    def fig9(ax, g, v):
        r = series("compare", g, v)
        ys = []
        for m in (*METHODS, *BASELINES):
            if m not in r.local.x1:
                continue
            e = (r.remote.q - r.local.x1[m])[::step]
            for j, ls in ((0, "-"), (1, "--")):
                ax.plot(r.remote.t[::step], e[:, j], color=c(method_color(m)), ls=ls, lw=0.8,
                        label=f"{m} eps1_{'ab'[j]}" + (label_div(r, m) if j == 0 else ""))
                ys.append(e[:, j])
        ax.set_ylabel("rad")
        return ys

    draws = {"fig2_torque.png": fig2, "fig3_angles.png": joint_fig("x1"),
             "fig4_velocities.png": joint_fig("x2"), "fig5_e2.png": fig5,
             "fig6_eps1.png": err_fig("eps1"), "fig7_eps2.png": err_fig("eps2"),
             "fig8_delays.png": fig8, "fig9_methods.png": fig9}
    values = _figure_values(ex)
    figs = [(name, title.format(**values), draws[name])
            for name, title in plan.FIGURES.items()]
    for name, title, draw in figs:
        _grid_figure(out / name, title, draw)
        files.append(name)
    files.append(_tuned_figure(ex, out, tuned, step))
    return files


def _tuned_figure(ex: Experiments, out: Path, tuned: dict[float, dict[str, Any]],
                  step: int) -> str:
    from matplotlib.figure import Figure

    from telerecon.palette import SMDO_COLOR

    fig = Figure(figsize=(12, 3.6))
    axes = fig.subplots(1, 2, sharex=True)
    for ax, g in zip(axes, GRAVITY, strict=True):
        printed = ex.result(Exp("ideal", g, "printed"))
        tr = ex.result(Exp("ideal", g, tuned=True))
        t = printed.remote.t[::step]
        ys = []
        for j, ls in ((0, "-"), (1, "--")):
            ax.plot(t, printed.remote.tau[::step, j], "k", ls=ls, lw=1, label=f"tau_{'ab'[j]}")
            ax.plot(t, printed.remote.tau_hat[::step, j], color=(0.7, 0.7, 0.7), ls=ls, lw=1,
                    label=f"tau_hat_{'ab'[j]} printed gains")
            ax.plot(t, tr.remote.tau_hat[::step, j], color=_rgb(SMDO_COLOR), ls=ls, lw=1,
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
    fig.suptitle(plan.TUNED_FIGURE.format(**_figure_values(ex)), fontsize=11)
    name = "fig2_tuned.png"
    _save(fig, out / name)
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
    res = compute(base)
    files = make_figures(res.ex, out, res.tuned)
    elapsed = time.perf_counter() - t0
    numbers = report_numbers(res)
    write_unless_only_the_date_changed(
        out / "REPRODUCTION.md",
        lambda date, secs: markdown(res, files, secs, command, base or {}, date=date),
        dt.date.today().isoformat(), elapsed)
    write_if_changed(out / "reproduction.json", json.dumps(numbers, indent=1, sort_keys=True,
                                                       default=_json_default))
    return numbers


def write_if_changed(path: Path, text: str) -> bool:
    """Write ``text`` to ``path`` unless the file holds it already; whether it was written."""
    try:
        if path.read_text() == text:
            return False
    except (OSError, UnicodeDecodeError):
        pass
    atomic_write_text(path, text)
    return True


def _generated_when(text: str) -> tuple[str, float] | None:
    """The date and run time (s) REPRODUCTION.md's "Generated by" line names, or None."""
    m = re.search(r"^Generated by `.*?` on (\d{4}-\d{2}-\d{2}) in (\d+) s \(", text, re.M)
    return (m.group(1), float(m.group(2))) if m else None


def write_unless_only_the_date_changed(path: Path, render: Callable[[str, float], str],
                                       date: str, elapsed: float) -> bool:
    """Write ``render(date, elapsed)`` to ``path`` unless only the date or run time changed.

    The report is tracked (docs/REPRODUCTION.md): a rerun whose numbers and
    verdicts are the same must leave it as it is, not dirty the tree with a new
    date.  So the text is rendered again with the date and run time the file
    there names; if that is the file, byte for byte, nothing is written.  Any
    other change (a number, a verdict, a version) writes the new text, with
    today's date.  Returns whether the file was written.
    """
    try:
        old = path.read_text()
    except (OSError, UnicodeDecodeError):
        old = None
    when = _generated_when(old) if old is not None else None
    if when is not None and render(*when) == old:
        return False
    atomic_write_text(path, render(date, elapsed))
    return True


def _json_default(o):
    if isinstance(o, np.floating | np.integer):
        return o.item()
    raise TypeError(type(o))


def report_numbers(res: Results) -> dict[str, Any]:
    """What ``reproduction.json`` holds: every run's config and metrics, searches, verdicts."""
    runs = {run_name(e): {"preset": r.preset, "set": r.overrides, "metrics": r.result.metrics}
            for e, r in res.ex.runs.items()}
    return {"runs": runs, "tuned_smdo": {str(g): t for g, t in res.tuned.items()},
            "fair": res.fair, "speed": res.speed,
            "claims": {setting_name(k): [{f: c[f] for f in ("id", "ours", "verdict", "reason")}
                                         for c in cl] for k, cl in res.claims.items()},
            "phi_max_at": {str(g): t for g, t in res.phi_at.items()}}


def _and(items: Iterable[str], empty: str = TEXT["nowhere"]) -> str:
    items = list(items)
    if not items:
        return empty
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _setting_text(k: Setting) -> str:
    return TEXT["setting"].format(g=k[0], variant=k[1])


def best_text(claim_sets: dict[Setting, list[dict[str, Any]]]) -> str:
    """The tally table and the sentence naming the setting(s) with most claims reproduced."""
    counts = tally(claim_sets)
    table = _md_table(["setting", "claims reproduced", "partly"],
                      [[_setting_text(k), TEXT["tally_cell"].format(n=a, total=n),
                        TEXT["tally_cell"].format(n=p, total=n)]
                       for k, (a, p, n) in counts.items()])
    top = max(a for a, _, _ in counts.values())
    best = [k for k, (a, _, _) in counts.items() if a == top]
    total = counts[best[0]][2]
    if len(best) == 1:
        line = TEXT["best_one"].format(setting=_setting_text(best[0]), n=top, total=total)
    else:
        line = TEXT["best_tie"].format(settings=_and(f"**{_setting_text(k)}**" for k in best),
                                       n=top, total=total)
    return table + "\n" + line


def gravity_facts(g: float, settings: dict[Setting, dict[str, Any]],
                  claim_sets: dict[Setting, list[dict[str, Any]]],
                  fair: Sequence[dict[str, Any]]) -> str:
    """One bullet: what the numbers at gravity ``g`` show, over both SMDO readings."""
    keys = [(g, v) for v in VARIANTS if (g, v) in settings]
    s0 = settings[keys[0]]
    facts = []
    statuses = []
    for k in keys:
        p = settings[k]["ideal"]["proposed"]
        statuses.append(TEXT["status_div"].format(t=p["diverged_at"], variant=k[1])
                        if p["diverged"] else
                        TEXT["status_conv"].format(variant=k[1], ise=_fmt(p["ise_q"])))
    facts.append(TEXT["paper_setting"].format(d=s0["ideal_delay"], Kp=s0["ideal_Kp"],
                                              statuses=_and(statuses)))
    counts = tally({k: claim_sets[k] for k in keys})
    facts.append(TEXT["claims_count"].format(items=", ".join(
        TEXT["claims_item"].format(n=a, partly=p, total=n, variant=k[1])
        for k, (a, p, n) in counts.items())))
    ok = THRESHOLDS["tau_ok"]
    rels = [(k[1], settings[k]["tau_rel"]) for k in keys if settings[k]["tau_rel"] is not None]
    above = [TEXT["rel_item"].format(rel=r, variant=v) for v, r in rels if r >= ok]
    below = [TEXT["rel_item"].format(rel=r, variant=v) for v, r in rels if r < ok]
    if above:
        facts.append(TEXT["lag"].format(items=_and(above), ok=ok)
                     + (TEXT["lag_below"].format(items=_and(below)) if below else ""))
    items = []
    for k in keys:
        c = settings[k]["compare"]
        ratio = ise_ratio(c["proposed"]["ise_q"], c["hgp"]["ise_q"])
        items.append(TEXT["pct_item"].format(pct=100 * ratio, variant=k[1]) if ratio is not None
                     else TEXT["undefined_item"].format(variant=k[1], who=_and(
                         [m for m in ("proposed", "hgp") if c[m]["diverged"]], "none")))
    facts.append(TEXT["hgp_share"].format(d=s0["compare_delay"], Kp=s0["compare_Kp"],
                                          theta=s0["compare_theta"], items=_and(items)))
    fp, fh = (_fair_cell(fair, g, s0["compare_delay"], m) for m in ("proposed", "hgp"))
    if fp and fh and fp["best_ise"] is not None and fh["best_ise"] is not None:
        facts.append(TEXT["hgp_fair"].format(d=s0["compare_delay"], kp=fp["best_gain"],
                                             th=fh["best_gain"],
                                             pct=100 * fp["best_ise"] / fh["best_ise"]))
    facts.append(baselines_fact(settings, keys))
    return TEXT["by_gravity"].format(g=g, facts="; ".join(facts))


def baselines_fact(settings: dict[Setting, dict[str, Any]], keys: Sequence[Setting]) -> str:
    """How the proposed observer does against the naive baselines in the compare run."""
    items = []
    for k in keys:
        s = settings[k]
        p, bl = s["compare"]["proposed"], s["baselines"]["compare"]
        best = best_baseline(bl)
        v = rule_beats_baselines(p["ise_q"], {m: x["ise_q"] for m, x in bl.items()})
        if v == REPRODUCED:
            items.append(TEXT["bl_beats"].format(variant=k[1]))
        elif p["diverged"]:
            items.append(TEXT["bl_diverges"].format(
                variant=k[1], t=p["diverged_at"],
                who=_and([m for m, x in bl.items() if not x["diverged"]], "none")))
        else:
            better = [m for m, x in bl.items() if x["ise_q"] is not None
                      and x["ise_q"] <= p["ise_q"]]
            items.append(TEXT["bl_loses"].format(variant=k[1], who=_and(better),
                                                 best=best[0], ise=_fmt(best[1]),
                                                 prop=_fmt(p["ise_q"]),
                                                 factor=p["ise_q"] / best[1]))
    s0 = settings[keys[0]]
    return TEXT["bl_fact"].format(d=s0["compare_delay"], Kp=s0["compare_Kp"],
                                  items=_and(items))


def speed_wins(speed: Sequence[dict[str, Any]], g: float
               ) -> tuple[list[float], list[float], list[float]]:
    """The omega_b where the proposed observer beats every baseline, where some method of
    the paper does, and where a baseline has the lowest ISE of all."""
    won, paper_won, bl_best = [], [], []
    for w in dict.fromkeys(x["omega_b"] for x in speed if x["gravity"] == g):
        ise = {x["method"]: x["ise_q"] for x in speed if x["gravity"] == g and x["omega_b"] == w}
        bl = {m: ise[m] for m in BASELINES if m in ise}
        wins = {m: rule_beats_baselines(ise[m], bl) == REPRODUCED for m in METHODS if m in ise}
        if wins.get("proposed"):
            won.append(w)
        if any(wins.values()):
            paper_won.append(w)
        conv = [(v, m) for m, v in ise.items() if v is not None]
        if conv and min(conv)[1] in BASELINES:
            bl_best.append(w)
    return won, paper_won, bl_best


def speed_text(speed: Sequence[dict[str, Any]]) -> str:
    """The baselines against a faster reference: one table per gravity, and what it shows."""
    if not speed:
        return ""
    x0 = speed[0]
    omegas = list(dict.fromkeys(x["omega_b"] for x in speed))
    L = [TEXT["speed"].format(omegas=_and([f"{w:g}" for w in omegas]), d=x0["delay"],
                              Kp=x0["Kp"])]
    facts = []
    for g in GRAVITY:
        if not any(x["gravity"] == g for x in speed):
            continue
        rows = []
        for w in omegas:
            cell = {x["method"]: x for x in speed if x["gravity"] == g and x["omega_b"] == w}
            conv = [(x["ise_q"], m) for m, x in cell.items() if x["ise_q"] is not None]
            rows.append([f"{w:g}", f"{w * x0['delay']:.2g}",
                         *[_status(cell[m]) if m in cell else "-"
                                     for m in (*METHODS, *BASELINES)],
                         min(conv)[1] if conv else "none"])
        L.append(TEXT["speed_g"].format(g=g))
        L.append(_md_table(["omega_b (rad/s)", "omega_b d (rad)",
                            *[LABELS[m] for m in (*METHODS, *BASELINES)],
                            "best"], rows))
        won, paper_won, bl_best = speed_wins(speed, g)
        def at(ws: list[float]) -> str:
            return (TEXT["omegas"].format(items=_and([f"{w:g}" for w in ws])) if ws
                    else TEXT["no_omega"])

        facts.append(TEXT["speed_fact"].format(g=g, won=at(won), paper_won=at(paper_won),
                                               bl_best=at(bl_best)))
    L += ["", *facts, ""]
    return "\n".join(L)


def baselines_text(settings: dict[Setting, dict[str, Any]],
                   claim_sets: dict[Setting, list[dict[str, Any]]],
                   tuned_runs: dict[float, dict[str, dict[str, Any]]],
                   tuned: dict[float, dict[str, Any]], fair: Sequence[dict[str, Any]]) -> str:
    """The baselines beside the paper's methods, and why the simplest one does so well."""
    L = [TEXT["baselines"]]
    head = ["setting", "run", *[LABELS[m] for m in (*METHODS, *BASELINES)], "verdict"]
    rows = []
    for k, s in settings.items():
        verdict_ = next(c["verdict"] for c in claim_sets[k] if c["id"] == "table1_baselines")
        for run, d, kp in (("compare", s["compare_delay"], s["compare_Kp"]),
                           ("ideal", s["ideal_delay"], s["ideal_Kp"])):
            met = {**s[run], **s["baselines"][run]}
            rows.append([_setting_text(k), TEXT["bl_run"].format(run=run, d=d, Kp=kp),
                         *[_status(met[m]) if m in met else "-"
                           for m in (*METHODS, *BASELINES)],
                         f"**{verdict_}**" if run == "compare" else ""])
    L.append(_md_table(head, rows))
    L.append(TEXT["bl_why"])
    for g in GRAVITY:
        k = (g, "printed")
        if k not in settings:
            continue
        s = settings[k]
        mo = s["motion"]
        if mo["acc_rms"] is None:
            continue
        d = s["compare_delay"]
        rms = mo["rms_e1"]
        line = TEXT["bl_why_g"].format(
            g=g, d=d, acc=mo["acc_rms"], bound=0.5 * d * d * mo["acc_rms"],
            ex="-" if "extrapolate" not in rms else f"{rms['extrapolate']:.3g}",
            prop=(TEXT["bl_div"] if "proposed" not in rms else
                  TEXT["bl_prop"].format(rms=rms["proposed"])),
            rel="-" if s["tau_rel"] is None else f"{s['tau_rel']:.2f}")
        if g in tuned_runs and g in tuned:
            tp = tuned_runs[g]["compare"]
            best = best_baseline(s["baselines"]["compare"])
            if best is not None:
                prop = (TEXT["bl_tuned_div"].format(t=tp["diverged_at"]) if tp["diverged"]
                        else TEXT["bl_tuned_ise"].format(ise=_fmt(tp["ise_q"])))
                line += TEXT["bl_tuned"].format(rel=tuned[g]["best"]["rel"], prop=prop,
                                                best=best[0], ise=_fmt(best[1]))
                closes = tp["ise_q"] is not None and tp["ise_q"] < best[1]
                line += TEXT["bl_tuned_closes" if closes else "bl_tuned_gap"]
        L.append(line)
    L.append("")
    for g in GRAVITY:
        won, lost = fair_wins(fair, g)
        if won or lost:
            L.append(TEXT["bl_fair"].format(g=g, text=fair_sentence(won, lost)))
    return "\n".join(L) + "\n"


def headline_text(settings: dict[Setting, dict[str, Any]],
                  claim_sets: dict[Setting, list[dict[str, Any]]],
                  fair: Sequence[dict[str, Any]]) -> str:
    gs = [g for g in GRAVITY if any(k[0] == g for k in settings)]
    return "\n".join([TEXT["headline"], best_text(claim_sets), "",
                      *(gravity_facts(g, settings, claim_sets, fair) for g in gs), ""])


def table1_text(settings: dict[Setting, dict[str, Any]]) -> str:
    """Table 1 beside ours, each setting's compare run."""
    s0 = next(iter(settings.values()))
    head = ["method", "paper", "%"]
    for g, v in settings:
        head += [f"g={g:g} {v}", "%"]
    rows = []
    for m in (*METHODS, *BASELINES):
        row = ([LABELS[m], f"{PAPER_TABLE1[m]:.4f}",
                f"{100 * PAPER_TABLE1[m] / PAPER_TABLE1['hgp']:.0f} %"] if m in PAPER_TABLE1
               else [LABELS[m], "-", "-"])
        for s in settings.values():
            c = {**s["compare"], **s["baselines"]["compare"]}
            if m not in c:
                row += ["-", "-"]
                continue
            val, ref = c[m]["ise_q"], c["hgp"]["ise_q"]
            row += [_status(c[m]), f"{100 * val / ref:.0f} %" if val is not None and ref
                    else "-"]
        rows.append(row)
    thetas = sorted({s["compare_theta"] for s in settings.values()})
    return "\n".join([TEXT["table1"].format(d=s0["compare_delay"], Kp=s0["compare_Kp"]),
                      _md_table(head, rows),
                      TEXT["table1_note"].format(theta=_and([f"{t:g}" for t in thetas]))])


def claims_text(settings: dict[Setting, dict[str, Any]],
                claim_sets: dict[Setting, list[dict[str, Any]]]) -> str:
    L = [TEXT["claims"]]
    for (g, v), cl in claim_sets.items():
        L.append(TEXT["claims_setting"].format(g=g, variant=v))
        L.append(_md_table(["figure", "paper's claim", "paper", "ours", "rule", "verdict",
                            "why, from the numbers"],
                           [[c["figure"], c["claim"], c["paper"], c["ours"], c["rule"],
                             f"**{c['verdict']}**", c["reason"]] for c in cl]))
        L.append("")
    return "\n".join(L)


def tuned_text(settings: dict[Setting, dict[str, Any]], tuned: dict[float, dict[str, Any]],
               tuned_runs: dict[float, dict[str, dict[str, Any]]]) -> str:
    """The gain search: why it is there (the numbers), its grid, and its outcome."""
    ok = THRESHOLDS["tau_ok"]
    lag = [TEXT["setting_rel"].format(g=k[0], variant=k[1], rel=s["tau_rel"])
           for k, s in settings.items() if s["tau_rel"] is not None and s["tau_rel"] >= ok]
    sm = next(iter(settings.values()))["smdo"]
    L = [TEXT["tuned"],
         (TEXT["tuned_lag"].format(ok=ok, items=_and(lag)) if lag else
          TEXT["tuned_nolag"].format(ok=ok))
         + TEXT["tuned_grid"].format(l1=SMDO_GRID["lambda1"], l3=SMDO_GRID["lambda3"],
                                     l4=SMDO_GRID["lambda4"], l5=sm["lambda5"], k=sm["k"],
                                     evaluated=next(iter(tuned.values()))["evaluated"])]
    rows = []
    for g, t in tuned.items():
        b = t["best"]
        sp = settings[g, "printed"]
        rows.append([f"{g:g}", f"{t['printed']:.3f}",
                     f"{b['variant']}: l1 = l2 = {b['lambda1']:g}, l3 = {b['lambda3']:g}, "
                     f"l4 = {b['lambda4']:g}", f"{b['rel']:.3f}",
                     f"{_status(sp['ideal']['proposed'])} / "
                     f"{_status(tuned_runs[g]['ideal'])}",
                     f"{_status(sp['compare']['proposed'])} / "
                     f"{_status(tuned_runs[g]['compare'])}",
                     f"{t['phi'][1]:.3g} (max {t['phi'][0]:.3g})"])
    L.append(_md_table(["g", "torque error, printed gains", "best gains", "torque error, "
                        "tuned", "ideal proposed ISE printed / tuned",
                        "compare proposed ISE printed / tuned",
                        "measured phi, 99th percentile (max)"], rows))
    return "\n".join(L)


def _side(rate: float, phi: float) -> str:
    return "above" if rate > phi else ("below" if rate < phi else "equal to")


def theorem1_text(settings: dict[Setting, dict[str, Any]], tuned: dict[float, dict[str, Any]],
                  phi_at: dict[float, float]) -> str:
    """Theorem 1's gains against the measured phi, from the numbers.

    etahat can move no faster than l3 (printed reading) or k l3 (k_scaled) per
    second from its sgn term, and Assumption 2's phi bounds how fast eta moves:
    the super-twisting's usual sufficient condition asks the first to exceed
    the second.
    """
    max_at = []
    for g, t in phi_at.items():
        s = settings[g, "printed"]
        # the maximum sits on the ramp's end when within a few samples of it
        at_ramp = s["ramp_end"] is not None and abs(t - s["ramp_end"]) <= 10 * s["dt"]
        max_at.append(TEXT["max_at_ramp" if at_ramp else "max_at"].format(t=t, g=g))
    lines = [TEXT["theorem1"].format(max_at=_and(max_at))]
    printed_ok, printed_small, tuned_ok, tuned_small = [], [], [], []
    ok = THRESHOLDS["tau_ok"]
    for g, tg in tuned.items():
        phi = tg["phi"][1]
        b = tg["best"]
        sm = settings[g, "printed"]["smdo"]
        rates = {v: sgn_rate(v, sm["lambda3"], sm["k"]) for v in VARIANTS}
        rate_t = sgn_rate(b["variant"], b["lambda3"], sm["k"])
        lines.append(TEXT["theorem1_g"].format(
            g=g, phi=phi, rate_p=rates["printed"], rate_k=rates["k_scaled"],
            sides=", ".join(TEXT["side"].format(variant=v, side=_side(r, phi))
                            for v, r in rates.items()),
            variant=b["variant"], l3=b["lambda3"], rate_t=rate_t, printed=tg["printed"],
            tuned=b["rel"]))
        printed_ok += [f"g = {g:g} ({v})" for v, r in rates.items() if r > phi]
        printed_small += [f"g = {g:g} ({v})" for v in VARIANTS
                          if (g, v) in settings and settings[g, v]["tau_rel"] is not None
                          and settings[g, v]["tau_rel"] < ok]
        if rate_t > phi:
            tuned_ok.append(f"g = {g:g}")
        if b["rel"] < ok:
            tuned_small.append(f"g = {g:g}")
    lines.append(TEXT["theorem1_end"].format(
        printed_ok=_and(printed_ok), tuned_ok=_and(tuned_ok), ok=ok,
        printed_small=_and(printed_small), tuned_small=_and(tuned_small)))
    return "\n".join(lines)


def fair_text(fair: Sequence[dict[str, Any]]) -> str:
    L = [TEXT["fair"].format(n=len(KP_BUDGET), kp=KP_BUDGET, theta=THETA_BUDGET)]
    for g in GRAVITY:
        L.append(TEXT["fair_g"].format(g=g))
        rows = []
        for d in FAIR_DELAYS:
            row = [f"{d:g}"]
            cells = {m: _fair_cell(fair, g, d, m) for m in (*METHODS, *BASELINES)}
            cells = {m: f for m, f in cells.items() if f is not None}
            for m, f in cells.items():
                if f["gain"] is None:  # a baseline: no gain to search
                    row.append(_fmt(f["best_ise"]))
                    continue
                row.append(TEXT["fair_none"] if f["best_ise"] is None else
                           TEXT["fair_cell"].format(
                               ise=_fmt(f["best_ise"]), gain="theta" if m == "hgp" else "Kp",
                               best=f["best_gain"], converged=f["converged"],
                               tried=f["tried"]))
            winners = [(f["best_ise"], m) for m, f in cells.items() if f["best_ise"] is not None]
            row.append(min(winners)[1] if winners else "none")
            rows.append(row)
        shown = [m for m in (*METHODS, *BASELINES) if _fair_cell(fair, g, FAIR_DELAYS[0], m)]
        L.append(_md_table(["d (s)", *[LABELS[m] for m in shown], "best"], rows))
        L.append("")
    return "\n".join(L)


def theorem2_text(fair: Sequence[dict[str, Any]],
                  settings: dict[Setting, dict[str, Any]] | None = None) -> str:
    """What the fair comparison says about Theorem 2's d < 2 kappa delta / (3 Kp^2)."""
    lines = [TEXT["theorem2"]]
    for g in GRAVITY:
        for m in ("proposed", "no_torque"):
            gains = [_fair_cell(fair, g, d, m)["best_gain"] for d in FAIR_DELAYS]
            known = [k for k in gains if k is not None]
            if not known:
                verdict_ = TEXT["kp_none"]
            elif all(k == max(KP_BUDGET) for k in known):
                verdict_ = TEXT["kp_max"].format(kp=max(KP_BUDGET))
            elif all(a >= b for a, b in itertools.pairwise(known)):
                verdict_ = TEXT["kp_falls"]
            else:
                verdict_ = TEXT["kp_none_trend"]
            shown = ", ".join(f"d = {d:g}: {'-' if k is None else f'{k:g}'}"
                              for d, k in zip(FAIR_DELAYS, gains, strict=True))
            lines.append(TEXT["theorem2_kp"].format(g=g, label=LABELS[m], shown=shown,
                                                    verdict=verdict_))
    for g in GRAVITY:
        pairs = []
        for d in FAIR_DELAYS:
            a, b = (_fair_cell(fair, g, d, m)["best_ise"] for m in ("proposed", "no_torque"))
            if a is not None and b is not None:
                pairs.append(f"d = {d:g}: {100 * a / b:.0f} %")
        if pairs:
            line = TEXT["theorem2_share"].format(g=g, pairs="; ".join(pairs))
            s = (settings or {}).get((g, "printed"))
            share = s and ise_ratio(s["compare"]["proposed"]["ise_q"],
                                    s["compare"]["no_torque"]["ise_q"])
            if share is not None and s is not None:
                line += TEXT["theorem2_table1"].format(Kp=s["compare_Kp"],
                                                       d=s["compare_delay"], pct=100 * share)
            lines.append(line)
    return "\n".join(lines) + "\n"


def markdown(res: Results, files: Sequence[str], elapsed: float, command: str,
             base: dict[str, Any], date: str | None = None) -> str:
    """REPRODUCTION.md: the plan's template, filled with the computed numbers.

    ``date`` (ISO, default today) and ``elapsed`` (s) are the only parts that
    are not numbers of the runs (see :func:`write_unless_only_the_date_changed`).
    """
    import mujoco

    L = [TEXT["title"],
         TEXT["generated"].format(command=command, date=date or dt.date.today().isoformat(),
                                  elapsed=elapsed, mujoco=mujoco.__version__,
                                  numpy=np.__version__, python=platform.python_version(),
                                  machine=platform.machine())]
    if base:
        L.append(TEXT["base"].format(base=base))
    L.append(TEXT["swept"])
    L.append(headline_text(res.settings, res.claims, res.fair))
    L.append(table1_text(res.settings))
    L.append(baselines_text(res.settings, res.claims, res.tuned_runs, res.tuned, res.fair))
    L.append(speed_text(res.speed))
    L.append(claims_text(res.settings, res.claims))
    L.append(TEXT["figures"])
    L += [f"![{f}]({f})\n" for f in files]
    L.append(tuned_text(res.settings, res.tuned, res.tuned_runs))
    L.append(theorem1_text(res.settings, res.tuned, res.phi_at))
    L.append(fair_text(res.fair))
    L.append(theorem2_text(res.fair, res.settings))
    L.append(TEXT["made"].format(command=command, elapsed=elapsed))
    return "\n".join(L)
