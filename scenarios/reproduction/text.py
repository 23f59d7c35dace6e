"""REPRODUCTION.md's sections: the plan's templates filled with the typed results.

Every builder takes typed numbers (:mod:`.results`) and returns markdown; the
words are :data:`.plan.TEXT`'s, so the text can only say what the numbers say.
"""

from __future__ import annotations

import datetime as dt
import itertools
import platform
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from telerecon.local.registry import BASELINES

from .plan import (
    FAIR_DELAYS,
    GRAVITY,
    KP_BUDGET,
    LABELS,
    PAPER_TABLE1,
    SMDO_GRID,
    TEXT,
    THETA_BUDGET,
    THRESHOLDS,
    VARIANTS,
)
from .results import (
    METHODS,
    FairRow,
    MethodNumbers,
    Setting,
    SettingNumbers,
    SpeedRow,
    TunedResult,
    and_list,
    fmt,
    ise_ratio,
    sgn_rate,
)
from .rules import (
    REPRODUCED,
    Claim,
    best_baseline,
    fair_cell,
    fair_pair,
    fair_sentence,
    fair_wins,
    ise_of,
    rule_beats_baselines,
    tally,
)

if TYPE_CHECKING:
    from .experiments import Results

ALL = (*METHODS, *BASELINES)  # the column order of every table


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _setting_text(k: Setting) -> str:
    return TEXT["setting"].format(g=k[0], variant=k[1])


def _cells(methods: Mapping[str, MethodNumbers]) -> list[str]:
    """One table row's method cells, in :data:`ALL`'s order; '-' where a method did not run."""
    return [methods[m].status() if m in methods else "-" for m in ALL]


# ---------------------------------------------------------------------- the headline


def best_text(claim_sets: Mapping[Setting, list[Claim]]) -> str:
    """The tally table and the sentence naming the setting(s) with most claims reproduced."""
    counts = tally(claim_sets)
    table = md_table(["setting", "claims reproduced", "partly"],
                     [[_setting_text(k), TEXT["tally_cell"].format(n=a, total=n),
                       TEXT["tally_cell"].format(n=p, total=n)]
                      for k, (a, p, n) in counts.items()])
    top = max(a for a, _, _ in counts.values())
    best = [k for k, (a, _, _) in counts.items() if a == top]
    total = counts[best[0]][2]
    if len(best) == 1:
        line = TEXT["best_one"].format(setting=_setting_text(best[0]), n=top, total=total)
    else:
        line = TEXT["best_tie"].format(
            settings=and_list(f"**{_setting_text(k)}**" for k in best), n=top, total=total)
    return table + "\n" + line


def _status_fact(settings: Mapping[Setting, SettingNumbers], keys: Sequence[Setting]) -> str:
    """The proposed observer in the paper's setting (the ideal run), per reading."""
    statuses = []
    for k in keys:
        p = settings[k].ideal.methods["proposed"]
        statuses.append(TEXT["status_div"].format(t=p.diverged_at, variant=k[1])
                        if p.diverged else
                        TEXT["status_conv"].format(variant=k[1], ise=fmt(p.ise_q)))
    s0 = settings[keys[0]]
    return TEXT["paper_setting"].format(d=s0.ideal.delay, Kp=s0.ideal.Kp,
                                        statuses=and_list(statuses))


def _lag_fact(settings: Mapping[Setting, SettingNumbers], keys: Sequence[Setting]) -> str | None:
    """Where the torque estimate lags (above Fig. 2's threshold), if anywhere."""
    ok = THRESHOLDS["tau_ok"]
    rels = [(k[1], settings[k].tau_rel) for k in keys if settings[k].tau_rel is not None]
    above = [TEXT["rel_item"].format(rel=r, variant=v) for v, r in rels if r >= ok]
    below = [TEXT["rel_item"].format(rel=r, variant=v) for v, r in rels if r < ok]
    if not above:
        return None
    return (TEXT["lag"].format(items=and_list(above), ok=ok)
            + (TEXT["lag_below"].format(items=and_list(below)) if below else ""))


def _hgp_fact(settings: Mapping[Setting, SettingNumbers], keys: Sequence[Setting]) -> str:
    """The proposed observer's ISE as a share of the high-gain predictor's, per reading."""
    items = []
    for k in keys:
        c = settings[k].compare.methods
        ratio = ise_ratio(c["proposed"].ise_q, c["hgp"].ise_q)
        items.append(TEXT["pct_item"].format(pct=100 * ratio, variant=k[1]) if ratio is not None
                     else TEXT["undefined_item"].format(variant=k[1], who=and_list(
                         [m for m in ("proposed", "hgp") if c[m].diverged], "none")))
    cr = settings[keys[0]].compare
    return TEXT["hgp_share"].format(d=cr.delay, Kp=cr.Kp, theta=cr.theta, items=and_list(items))


def gravity_facts(g: float, settings: Mapping[Setting, SettingNumbers],
                  claim_sets: Mapping[Setting, list[Claim]], fair: Sequence[FairRow]) -> str:
    """One bullet: what the numbers at gravity ``g`` show, over both SMDO readings."""
    keys = [(g, v) for v in VARIANTS if (g, v) in settings]
    facts = [_status_fact(settings, keys)]
    counts = tally({k: claim_sets[k] for k in keys})
    facts.append(TEXT["claims_count"].format(items=", ".join(
        TEXT["claims_item"].format(n=a, partly=p, total=n, variant=k[1])
        for k, (a, p, n) in counts.items())))
    lag = _lag_fact(settings, keys)
    if lag is not None:
        facts.append(lag)
    facts.append(_hgp_fact(settings, keys))
    cr = settings[keys[0]].compare
    pair = fair_pair(fair, g, cr.delay)
    if pair is not None:
        fp, fh = pair
        facts.append(TEXT["hgp_fair"].format(d=cr.delay, kp=fp.best_gain, th=fh.best_gain,
                                             pct=100 * fp.best_ise / fh.best_ise))
    facts.append(baselines_fact(settings, keys))
    return TEXT["by_gravity"].format(g=g, facts="; ".join(facts))


def baselines_fact(settings: Mapping[Setting, SettingNumbers], keys: Sequence[Setting]) -> str:
    """How the proposed observer does against the naive baselines in the compare run."""
    items = []
    for k in keys:
        c = settings[k].compare
        p, bl = c.methods["proposed"], c.baselines
        best = best_baseline(bl)
        if rule_beats_baselines(p.ise_q, ise_of(bl)) == REPRODUCED:
            items.append(TEXT["bl_beats"].format(variant=k[1]))
        elif p.diverged:
            items.append(TEXT["bl_diverges"].format(
                variant=k[1], t=p.diverged_at,
                who=and_list([m for m, x in bl.items() if not x.diverged], "none")))
        else:
            better = [m for m, x in bl.items() if x.ise_q is not None and x.ise_q <= p.ise_q]
            items.append(TEXT["bl_loses"].format(variant=k[1], who=and_list(better),
                                                 best=best[0], ise=fmt(best[1]),
                                                 prop=fmt(p.ise_q),
                                                 factor=p.ise_q / best[1]))
    cr = settings[keys[0]].compare
    return TEXT["bl_fact"].format(d=cr.delay, Kp=cr.Kp, items=and_list(items))


def headline_text(settings: Mapping[Setting, SettingNumbers],
                  claim_sets: Mapping[Setting, list[Claim]], fair: Sequence[FairRow]) -> str:
    gs = [g for g in GRAVITY if any(k[0] == g for k in settings)]
    return "\n".join([TEXT["headline"], best_text(claim_sets), "",
                      *(gravity_facts(g, settings, claim_sets, fair) for g in gs), ""])


# ---------------------------------------------------------------------- Table 1, the baselines


def table1_text(settings: Mapping[Setting, SettingNumbers]) -> str:
    """Table 1 beside ours, each setting's compare run."""
    s0 = next(iter(settings.values()))
    head = ["method", "paper", "%"]
    for g, v in settings:
        head += [f"g={g:g} {v}", "%"]
    rows = []
    for m in ALL:
        row = ([LABELS[m], f"{PAPER_TABLE1[m]:.4f}",
                f"{100 * PAPER_TABLE1[m] / PAPER_TABLE1['hgp']:.0f} %"] if m in PAPER_TABLE1
               else [LABELS[m], "-", "-"])
        for s in settings.values():
            c = s.compare.every
            if m not in c:
                row += ["-", "-"]
                continue
            val, ref = c[m].ise_q, c["hgp"].ise_q
            row += [c[m].status(), f"{100 * val / ref:.0f} %" if val is not None and ref
                    else "-"]
        rows.append(row)
    thetas = sorted({s.compare.theta for s in settings.values()})
    return "\n".join([TEXT["table1"].format(d=s0.compare.delay, Kp=s0.compare.Kp),
                      md_table(head, rows),
                      TEXT["table1_note"].format(theta=and_list([f"{t:g}" for t in thetas]))])


def _baselines_table(settings: Mapping[Setting, SettingNumbers],
                     claim_sets: Mapping[Setting, list[Claim]]) -> str:
    """Every method in the compare and ideal runs of each setting, and the baselines verdict."""
    head = ["setting", "run", *[LABELS[m] for m in ALL], "verdict"]
    rows = []
    for k, s in settings.items():
        verdict_ = next(c.verdict for c in claim_sets[k] if c.id == "table1_baselines")
        for name, run in (("compare", s.compare), ("ideal", s.ideal)):
            rows.append([_setting_text(k), TEXT["bl_run"].format(run=name, d=run.delay,
                                                                 Kp=run.Kp),
                         *_cells(run.every), f"**{verdict_}**" if name == "compare" else ""])
    return md_table(head, rows)


def _bl_why_line(s: SettingNumbers, tuned: TunedResult | None) -> str:
    """Why the constant-velocity extrapolation does so well at one gravity (printed SMDO)."""
    mo, d = s.motion, s.compare.delay
    rms = mo.rms_e1
    line = TEXT["bl_why_g"].format(
        g=s.gravity, d=d, acc=mo.acc_rms, bound=0.5 * d * d * mo.acc_rms,
        ex="-" if "extrapolate" not in rms else f"{rms['extrapolate']:.3g}",
        prop=(TEXT["bl_div"] if "proposed" not in rms else
              TEXT["bl_prop"].format(rms=rms["proposed"])),
        rel="-" if s.tau_rel is None else f"{s.tau_rel:.2f}")
    best = best_baseline(s.compare.baselines)
    if tuned is None or best is None:
        return line
    tp = tuned.runs["compare"]
    prop = (TEXT["bl_tuned_div"].format(t=tp.diverged_at) if tp.diverged
            else TEXT["bl_tuned_ise"].format(ise=fmt(tp.ise_q)))
    line += TEXT["bl_tuned"].format(rel=tuned.best.rel, prop=prop, best=best[0],
                                    ise=fmt(best[1]))
    closes = tp.ise_q is not None and tp.ise_q < best[1]
    return line + TEXT["bl_tuned_closes" if closes else "bl_tuned_gap"]


def baselines_text(settings: Mapping[Setting, SettingNumbers],
                   claim_sets: Mapping[Setting, list[Claim]],
                   tuned: Mapping[float, TunedResult], fair: Sequence[FairRow]) -> str:
    """The baselines beside the paper's methods, and why the simplest one does so well."""
    L = [TEXT["baselines"], _baselines_table(settings, claim_sets), TEXT["bl_why"]]
    for g in GRAVITY:
        s = settings.get((g, "printed"))
        if s is not None and s.motion.acc_rms is not None:
            L.append(_bl_why_line(s, tuned.get(g)))
    L.append("")
    for g in GRAVITY:
        won, lost = fair_wins(fair, g)
        if won or lost:
            L.append(TEXT["bl_fair"].format(g=g, text=fair_sentence(won, lost)))
    return "\n".join(L) + "\n"


# ---------------------------------------------------------------------- a faster reference


def speed_wins(speed: Sequence[SpeedRow], g: float
               ) -> tuple[list[float], list[float], list[float]]:
    """The omega_b where the proposed observer beats every baseline, where some method of
    the paper does, and where a baseline has the lowest ISE of all."""
    won, paper_won, bl_best = [], [], []
    for w in dict.fromkeys(x.omega_b for x in speed if x.gravity == g):
        ise = {x.method: x.ise_q for x in speed if x.gravity == g and x.omega_b == w}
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


def _speed_table(speed: Sequence[SpeedRow], g: float, omegas: Sequence[float]) -> str:
    rows = []
    for w in omegas:
        cell = {x.method: x for x in speed if x.gravity == g and x.omega_b == w}
        conv = [(x.ise_q, m) for m, x in cell.items() if x.ise_q is not None]
        rows.append([f"{w:g}", f"{w * speed[0].delay:.2g}",
                     *_cells({m: x.numbers for m, x in cell.items()}),
                     min(conv)[1] if conv else "none"])
    return md_table(["omega_b (rad/s)", "omega_b d (rad)", *[LABELS[m] for m in ALL], "best"],
                    rows)


def speed_text(speed: Sequence[SpeedRow]) -> str:
    """The baselines against a faster reference: one table per gravity, and what it shows."""
    if not speed:
        return ""
    x0 = speed[0]
    omegas = list(dict.fromkeys(x.omega_b for x in speed))
    L = [TEXT["speed"].format(omegas=and_list([f"{w:g}" for w in omegas]), d=x0.delay,
                              Kp=x0.Kp)]

    def at(ws: list[float]) -> str:
        return (TEXT["omegas"].format(items=and_list([f"{w:g}" for w in ws])) if ws
                else TEXT["no_omega"])

    facts = []
    for g in GRAVITY:
        if not any(x.gravity == g for x in speed):
            continue
        L.append(TEXT["speed_g"].format(g=g))
        L.append(_speed_table(speed, g, omegas))
        won, paper_won, bl_best = speed_wins(speed, g)
        facts.append(TEXT["speed_fact"].format(g=g, won=at(won), paper_won=at(paper_won),
                                               bl_best=at(bl_best)))
    L += ["", *facts, ""]
    return "\n".join(L)


# ---------------------------------------------------------------------- claims, searches


def claims_text(claim_sets: Mapping[Setting, list[Claim]]) -> str:
    L = [TEXT["claims"]]
    for (g, v), cl in claim_sets.items():
        L.append(TEXT["claims_setting"].format(g=g, variant=v))
        L.append(md_table(["figure", "paper's claim", "paper", "ours", "rule", "verdict",
                           "why, from the numbers"],
                          [[c.figure, c.claim, c.paper, c.ours, c.rule, f"**{c.verdict}**",
                            c.reason] for c in cl]))
        L.append("")
    return "\n".join(L)


def tuned_text(settings: Mapping[Setting, SettingNumbers],
               tuned: Mapping[float, TunedResult]) -> str:
    """The gain search: why it is there (the numbers), its grid, and its outcome."""
    ok = THRESHOLDS["tau_ok"]
    lag = [TEXT["setting_rel"].format(g=k[0], variant=k[1], rel=s.tau_rel)
           for k, s in settings.items() if s.tau_rel is not None and s.tau_rel >= ok]
    sm = next(iter(settings.values())).smdo
    L = [TEXT["tuned"],
         (TEXT["tuned_lag"].format(ok=ok, items=and_list(lag)) if lag else
          TEXT["tuned_nolag"].format(ok=ok))
         + TEXT["tuned_grid"].format(l1=SMDO_GRID["lambda1"], l3=SMDO_GRID["lambda3"],
                                     l4=SMDO_GRID["lambda4"], l5=sm.lambda5, k=sm.k,
                                     evaluated=next(iter(tuned.values())).evaluated)]
    rows = []
    for g, t in tuned.items():
        b = t.best
        sp = settings[g, "printed"]
        rows.append([f"{g:g}", f"{t.printed:.3f}",
                     f"{b.variant}: l1 = l2 = {b.lambda1:g}, l3 = {b.lambda3:g}, "
                     f"l4 = {b.lambda4:g}", f"{b.rel:.3f}",
                     f"{sp.ideal.methods['proposed'].status()} / {t.runs['ideal'].status()}",
                     f"{sp.compare.methods['proposed'].status()} / "
                     f"{t.runs['compare'].status()}",
                     f"{t.phi[1]:.3g} (max {t.phi[0]:.3g})"])
    L.append(md_table(["g", "torque error, printed gains", "best gains", "torque error, "
                       "tuned", "ideal proposed ISE printed / tuned",
                       "compare proposed ISE printed / tuned",
                       "measured phi, 99th percentile (max)"], rows))
    return "\n".join(L)


# ---------------------------------------------------------------------- the theorems


def _side(rate: float, phi: float) -> str:
    return "above" if rate > phi else ("below" if rate < phi else "equal to")


def _phi_max_at(settings: Mapping[Setting, SettingNumbers],
                tuned: Mapping[float, TunedResult]) -> str:
    """Where phi's maximum sits, per gravity: on the ramp's end when within a few samples."""
    max_at = []
    for g, tg in tuned.items():
        s, t = settings[g, "printed"], tg.phi_at
        at_ramp = s.ramp_end is not None and abs(t - s.ramp_end) <= 10 * s.dt
        max_at.append(TEXT["max_at_ramp" if at_ramp else "max_at"].format(t=t, g=g))
    return TEXT["theorem1"].format(max_at=and_list(max_at))


def theorem1_text(settings: Mapping[Setting, SettingNumbers],
                  tuned: Mapping[float, TunedResult]) -> str:
    """Theorem 1's gains against the measured phi, from the numbers.

    etahat can move no faster than l3 (printed reading) or k l3 (k_scaled) per
    second from its sgn term, and Assumption 2's phi bounds how fast eta moves:
    the super-twisting's usual sufficient condition asks the first to exceed
    the second.
    """
    lines = [_phi_max_at(settings, tuned)]
    printed_ok, printed_small, tuned_ok, tuned_small = [], [], [], []
    ok = THRESHOLDS["tau_ok"]
    for g, tg in tuned.items():
        phi, b = tg.phi[1], tg.best
        sm = settings[g, "printed"].smdo
        rates = {v: sgn_rate(v, sm.lambda3, sm.k) for v in VARIANTS}
        rate_t = sgn_rate(b.variant, b.lambda3, sm.k)
        lines.append(TEXT["theorem1_g"].format(
            g=g, phi=phi, rate_p=rates["printed"], rate_k=rates["k_scaled"],
            sides=", ".join(TEXT["side"].format(variant=v, side=_side(r, phi))
                            for v, r in rates.items()),
            variant=b.variant, l3=b.lambda3, rate_t=rate_t, printed=tg.printed, tuned=b.rel))
        printed_ok += [f"g = {g:g} ({v})" for v, r in rates.items() if r > phi]
        printed_small += [f"g = {g:g} ({v})" for v in VARIANTS
                          if (g, v) in settings and settings[g, v].tau_rel is not None
                          and settings[g, v].tau_rel < ok]
        if rate_t > phi:
            tuned_ok.append(f"g = {g:g}")
        if b.rel < ok:
            tuned_small.append(f"g = {g:g}")
    lines.append(TEXT["theorem1_end"].format(
        printed_ok=and_list(printed_ok), tuned_ok=and_list(tuned_ok), ok=ok,
        printed_small=and_list(printed_small), tuned_small=and_list(tuned_small)))
    return "\n".join(lines)


def _fair_row(fair: Sequence[FairRow], g: float, d: float) -> list[str]:
    """One delay's row of the fair comparison: each method's best, and the best of all."""
    row = [f"{d:g}"]
    cells = {m: fair_cell(fair, g, d, m) for m in ALL}
    cells = {m: f for m, f in cells.items() if f is not None}
    for m, f in cells.items():
        if f.gain is None:  # a baseline: no gain to search
            row.append(fmt(f.best_ise))
            continue
        row.append(TEXT["fair_none"] if f.best_ise is None else
                   TEXT["fair_cell"].format(ise=fmt(f.best_ise),
                                            gain="theta" if m == "hgp" else "Kp",
                                            best=f.best_gain, converged=f.converged,
                                            tried=f.tried))
    winners = [(f.best_ise, m) for m, f in cells.items() if f.best_ise is not None]
    row.append(min(winners)[1] if winners else "none")
    return row


def fair_text(fair: Sequence[FairRow]) -> str:
    L = [TEXT["fair"].format(n=len(KP_BUDGET), kp=KP_BUDGET, theta=THETA_BUDGET)]
    for g in GRAVITY:
        L.append(TEXT["fair_g"].format(g=g))
        rows = [_fair_row(fair, g, d) for d in FAIR_DELAYS]
        shown = [m for m in ALL if fair_cell(fair, g, FAIR_DELAYS[0], m)]
        L.append(md_table(["d (s)", *[LABELS[m] for m in shown], "best"], rows))
        L.append("")
    return "\n".join(L)


def _kp_trend(fair: Sequence[FairRow], g: float, m: str) -> str:
    """How method ``m``'s best Kp moves with the delay, in words."""
    gains = [fair_cell(fair, g, d, m).best_gain for d in FAIR_DELAYS]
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
    return TEXT["theorem2_kp"].format(g=g, label=LABELS[m], shown=shown, verdict=verdict_)


def _torque_share(fair: Sequence[FairRow], g: float,
                  settings: Mapping[Setting, SettingNumbers]) -> str | None:
    """The proposed ISE as a share of the one without torque estimation, at each delay."""
    pairs = []
    for d in FAIR_DELAYS:
        a, b = (fair_cell(fair, g, d, m).best_ise for m in ("proposed", "no_torque"))
        if a is not None and b is not None:
            pairs.append(f"d = {d:g}: {100 * a / b:.0f} %")
    if not pairs:
        return None
    line = TEXT["theorem2_share"].format(g=g, pairs="; ".join(pairs))
    s = settings.get((g, "printed"))
    share = s and ise_ratio(s.compare.methods["proposed"].ise_q,
                            s.compare.methods["no_torque"].ise_q)
    if share is not None and s is not None:
        line += TEXT["theorem2_table1"].format(Kp=s.compare.Kp, d=s.compare.delay,
                                               pct=100 * share)
    return line


def theorem2_text(fair: Sequence[FairRow],
                  settings: Mapping[Setting, SettingNumbers] | None = None) -> str:
    """What the fair comparison says about Theorem 2's d < 2 kappa delta / (3 Kp^2)."""
    lines = [TEXT["theorem2"]]
    lines += [_kp_trend(fair, g, m) for g in GRAVITY for m in ("proposed", "no_torque")]
    for g in GRAVITY:
        line = _torque_share(fair, g, settings or {})
        if line is not None:
            lines.append(line)
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- the file


def markdown(res: Results, files: Sequence[str], elapsed: float, command: str,
             base: Mapping[str, Any], date: str | None = None) -> str:
    """REPRODUCTION.md: the plan's template, filled with the computed numbers.

    ``date`` (ISO, default today) and ``elapsed`` (s) are the only parts that
    are not numbers of the runs (see :func:`.report.write_unless_only_the_date_changed`).
    """
    import mujoco

    L = [TEXT["title"],
         TEXT["generated"].format(command=command, date=date or dt.date.today().isoformat(),
                                  elapsed=elapsed, mujoco=mujoco.__version__,
                                  numpy=np.__version__, python=platform.python_version(),
                                  machine=platform.machine())]
    if base:
        L.append(TEXT["base"].format(base=base))
    L += [TEXT["swept"], headline_text(res.settings, res.claims, res.fair),
          table1_text(res.settings), baselines_text(res.settings, res.claims, res.tuned, res.fair),
          speed_text(res.speed), claims_text(res.claims), TEXT["figures"]]
    L += [f"![{f}]({f})\n" for f in files]
    L += [tuned_text(res.settings, res.tuned), theorem1_text(res.settings, res.tuned),
          fair_text(res.fair), theorem2_text(res.fair, res.settings),
          TEXT["made"].format(command=command, elapsed=elapsed)]
    return "\n".join(L)
