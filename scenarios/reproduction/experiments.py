"""Running the plan: the experiments, the gain searches, the fair and speed comparisons.

:func:`compute` runs everything :mod:`.plan` names and returns :class:`Results`,
typed numbers only (see :mod:`.results`); it writes nothing.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from telerecon.config import Config, load_scenario
from telerecon.engine import Case, CaseResult, RemoteCache, run_cases
from telerecon.local.registry import BASELINES
from telerecon.robot.nominal import build_nominal

from . import plan
from .plan import (
    FAIR_DELAYS,
    FIG8_DELAYS,
    GRAVITY,
    KP_BUDGET,
    SITUATIONS,
    SMDO_GRID,
    THETA_BUDGET,
    VARIANTS,
)
from .results import (
    METHODS,
    FairRow,
    MethodNumbers,
    RunNumbers,
    Setting,
    SettingNumbers,
    SmdoGains,
    SpeedRow,
    TunedGains,
    TunedResult,
    e2_rms,
    motion_numbers,
    peak_time,
    phi_stats,
)
from .rules import Claim, claims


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


def setting_numbers(ex: Experiments, g: float, v: str) -> SettingNumbers:
    """Every number the claims and the text use at one setting, from its runs and configs."""
    def at(preset: str, **kw: Any) -> CaseResult:
        return ex.result(Exp(preset, g, v, **kw))

    ideal, comp = at("ideal"), at("compare")
    cfg = ideal.config
    settled = ideal.metrics["smdo"]["tau_rel_rmse_settled"]
    ref = cfg.reference
    return SettingNumbers(
        gravity=g, variant=v,
        tau_rel=max(settled) if settled and None not in settled else None,
        peak_at=peak_time(ideal, "proposed"),
        ideal=RunNumbers.of(ideal), compare=RunNumbers.of(comp),
        smdo=SmdoGains(cfg.smdo.lambda1, cfg.smdo.lambda3, cfg.smdo.lambda5, cfg.smdo.k),
        ramp_end=ref.ramp_end if ref.kind == "paper" else None, dt=cfg.sim.dt,
        e2={s: e2_rms(at(s)) for s in SITUATIONS},
        situations={s: MethodNumbers.of(at(s).metrics["proposed"]) for s in SITUATIONS},
        delays={d: MethodNumbers.of(at("delays", delay=d).metrics["proposed"])
                for d in FIG8_DELAYS},
        motion=motion_numbers(comp))


# ---------------------------------------------------------------------- searches


def smdo_search(ex: Experiments, g: float) -> tuple[TunedGains, int, float]:
    """Grid search of the SMDO gains on the ideal plant; minimise the settled torque error.

    Returns the best point, how many were evaluated, and the printed gains' error.
    """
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
            rows.append(TunedGains(variant, l1, l1, l3, l4, float(rel.max())))
    rows.sort(key=lambda x: x.rel)  # stable: the first of equal errors, as the grid orders them
    return rows[0], len(rows), max(res.metrics["smdo"]["tau_rel_rmse_settled"])


def tune(ex: Experiments, g: float) -> TunedResult:
    """The gain search at gravity ``g``, the tuned presets rerun with its best gains, phi."""
    best, evaluated, printed = smdo_search(ex, g)
    ov = {"sim.gravity": g, "smdo.variant": best.variant,
          **{f"smdo.{k}": getattr(best, k) for k in ("lambda1", "lambda2", "lambda3", "lambda4")}}
    for preset in plan.TUNED_PRESETS:
        ex.run(Exp(preset, g, tuned=True), ov)
    phi_max, phi_99, phi_at = phi_stats(ex.result(Exp("ideal", g, "printed")))
    runs = {p: MethodNumbers.of(ex.result(Exp(p, g, tuned=True)).metrics["proposed"])
            for p in plan.TUNED_PRESETS}
    return TunedResult(best, evaluated, printed, (phi_max, phi_99), phi_at, runs)


def _cfg(preset: str, ov: dict[str, Any]) -> Config:
    return load_scenario(preset, ov).config


def _fair_cases(ex: Experiments, g: float) -> list[Case]:
    """Every gain of the budget for each method, and one run of the baselines, per delay."""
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
    return cases


def _fair_rows(res: list[CaseResult], g: float, d: float) -> list[FairRow]:
    """At delay ``d``: each method's best gain (lowest converged ISE), then the baselines."""
    out = []
    for m in METHODS:
        gain = "hgp_theta" if m == "hgp" else "Kp"
        tried = [(getattr(r.config.local, gain), r.metrics[m]["ise_q"]) for r in res
                 if r.config.channel.delay == d and m in r.metrics]
        conv = [(k, v) for k, v in tried if v is not None]
        best = min(conv, key=lambda kv: kv[1]) if conv else None
        out.append(FairRow(g, d, m, gain, best[0] if best else None,
                           best[1] if best else None, len(conv), len(tried)))
    for m in BASELINES:
        r = next(r for r in res if r.config.channel.delay == d and m in r.metrics)
        ise = r.metrics[m]["ise_q"]
        out.append(FairRow(g, d, m, None, None, ise, int(ise is not None), 1))
    return out


def fair_comparison(ex: Experiments) -> list[FairRow]:
    """Each method's best gain from the same budget, at each d and gravity setting."""
    out = []
    for g in GRAVITY:
        res = run_cases(_fair_cases(ex, g), cache=ex.cache)
        for d in FAIR_DELAYS:
            out += _fair_rows(res, g, d)
    return out


def speed_comparison(ex: Experiments) -> list[SpeedRow]:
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
                out.append(SpeedRow(g, w, m, met["ise_q"], met["diverged_at"], met["diverged"],
                                    r.config.channel.delay, r.config.local.Kp))
    return out


# ---------------------------------------------------------------------- everything


@dataclass
class Results:
    """Everything the report computed: the runs, the numbers per setting, claims, searches."""

    ex: Experiments
    settings: dict[Setting, SettingNumbers]
    claims: dict[Setting, list[Claim]]
    tuned: dict[float, TunedResult]
    fair: list[FairRow]
    speed: list[SpeedRow]


def compute(base: dict[str, Any] | None = None) -> Results:
    """Run every experiment of the plan and derive the numbers and claims; write nothing."""
    ex = Experiments(dict(base or {}))
    keys = list(itertools.product(GRAVITY, VARIANTS))
    for g, v in keys:
        run_setting(ex, g, v)
    tuned = {g: tune(ex, g) for g in GRAVITY}
    fair = fair_comparison(ex)
    speed = speed_comparison(ex)
    settings = {k: setting_numbers(ex, *k) for k in keys}
    # once per setting: the tally, the tables and the JSON all read these
    claim_sets = {k: claims(settings[k], tuned[k[0]], fair) for k in keys}
    return Results(ex, settings, claim_sets, tuned, fair, speed)
