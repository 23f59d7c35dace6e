"""The claims' rules (numbers in, verdict out) and the paper's claims at one setting.

Each rule is a small pure function; a diverged method's number is None.  Each
claim is one function of a setting's :class:`~.results.SettingNumbers` that
returns a :class:`Claim`: our number, the verdict, and, when short of
reproduced, why, in the plan's words filled with numbers.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from telerecon.local.registry import BASELINES

from .plan import (
    CELLS,
    CLAIMS,
    FAIR_DELAYS,
    FIG8_DELAYS,
    PAPER_TABLE1,
    SITUATIONS,
    TEXT,
    THRESHOLDS,
)
from .results import (
    FairRow,
    MethodNumbers,
    Setting,
    SettingNumbers,
    TunedResult,
    and_list,
    fmt,
    ise_ratio,
    sgn_rate,
)

REPRODUCED, PARTLY, NOT_REPRODUCED = "reproduced", "partly", "not reproduced"


# ---------------------------------------------------------------------- rules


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


def best_baseline(baselines: Mapping[str, MethodNumbers]) -> tuple[str, float] | None:
    """The converged baseline of lowest ISE, and its ISE; None if all diverged."""
    conv = [(m.ise_q, k) for k, m in baselines.items() if m.ise_q is not None]
    return (min(conv)[1], min(conv)[0]) if conv else None


def ise_of(methods: Mapping[str, MethodNumbers]) -> dict[str, float | None]:
    """Each method's ISE, as the rules take them (None: diverged)."""
    return {k: m.ise_q for k, m in methods.items()}


# ---------------------------------------------------------------------- the fair comparison


def fair_cell(fair: Sequence[FairRow], g: float, d: float, m: str) -> FairRow | None:
    return next((x for x in fair if x.gravity == g and x.delay == d and x.method == m), None)


def fair_pair(fair: Sequence[FairRow], g: float, d: float) -> tuple[FairRow, FairRow] | None:
    """The proposed and hgp rows at their best gains; None unless both ran and converged."""
    fp, fh = (fair_cell(fair, g, d, m) for m in ("proposed", "hgp"))
    if not (fp and fh and fp.best_ise is not None and fh.best_ise is not None):
        return None
    return fp, fh


def fair_wins(fair: Sequence[FairRow], g: float) -> tuple[list[float], list[float]]:
    """The delays of the fair comparison where the proposed observer at its best Kp beats
    every baseline, and those where it does not."""
    won, lost = [], []
    for d in FAIR_DELAYS:
        p = fair_cell(fair, g, d, "proposed")
        bl = {m: fair_cell(fair, g, d, m) for m in BASELINES}
        if p is None or any(b is None for b in bl.values()):
            continue
        ok = rule_beats_baselines(p.best_ise, {m: b.best_ise for m, b in bl.items()})
        (won if ok == REPRODUCED else lost).append(d)
    return won, lost


def fair_sentence(won: Sequence[float], lost: Sequence[float]) -> str:
    """Where the proposed observer at its best Kp beats every baseline, in words."""
    def ds(x: Sequence[float]) -> str:
        return and_list([f"d = {d:g} s" for d in x])
    if not won:
        return TEXT["fair_lost_all"].format(lost=ds(lost))
    if not lost:
        return TEXT["fair_won_all"].format(won=ds(won))
    return TEXT["fair_won_some"].format(won=ds(won), lost=ds(lost))


# ---------------------------------------------------------------------- claims


@dataclass(frozen=True)
class Claim:
    """One claim of the paper at one setting: the plan's words, our number and the verdict."""

    id: str
    figure: str
    claim: str
    paper: str
    rule: str
    ours: str
    verdict: str
    reason: str  # why, from the numbers; empty when reproduced


def _rule_text(key: str) -> str:
    th = THRESHOLDS
    return CLAIMS[key]["rule"].format(**th, ratio_lo_pct=100 * th["ratio_lo"],
                                      ratio_hi_pct=100 * th["ratio_hi"],
                                      abs_ok_pct=100 * th["abs_ok"])


def _claim(key: str, ours: str, v: str, why: list[str]) -> Claim:
    c = CLAIMS[key]
    return Claim(key, c["figure"], c["claim"], c["paper"], _rule_text(key), ours, v,
                 "; ".join(why) if v != REPRODUCED else "")


def diverged_names(metrics: Mapping[str, MethodNumbers], names: Sequence[str]) -> list[str]:
    """'<name> diverged at t = X s' for each of ``names`` whose run diverged."""
    return [CELLS["method_div"].format(method=n, t=metrics[n].diverged_at)
            for n in names if metrics[n].diverged]


def claim_fig2(s: SettingNumbers, tuned: TunedResult | None) -> Claim:
    """Fig. 2: the torque estimate; short of it, the lag, the sgn rate against phi, the tuned."""
    rel = s.tau_rel
    v = rule_torque(rel)
    why = []
    if rel is not None and v != REPRODUCED:
        why.append(CELLS["fig2_lag"].format(rel=rel, ok=THRESHOLDS["tau_ok"]))
        if tuned is not None:
            rate = sgn_rate(s.variant, s.smdo.lambda3, s.smdo.k)
            if rate < tuned.phi[1]:
                why.append(CELLS["fig2_rate"].format(rate=rate, phi=tuned.phi[1]))
            if tuned.best.rel < rel:
                why.append(CELLS["fig2_tuned"].format(tuned=tuned.best.rel))
    return _claim("fig2", CELLS["fig2_ours"].format(rel="-" if rel is None else f"{rel:.3f}"),
                  v, why)


def claim_fig3_4(s: SettingNumbers) -> Claim:
    p = s.ideal.methods["proposed"]
    v = rule_tracking(p.peak_q_err, p.diverged)
    if p.diverged:
        ours = CELLS["diverged_at"].format(t=p.diverged_at)
        return _claim("fig3_4", ours, v, [ours])
    peak = p.peak_q_err
    ours = CELLS["fig3_4_ours"].format(ise=fmt(p.ise_q),
                                       peak="-" if peak is None else f"{peak:.3f}")
    why = ([CELLS["fig3_4_peak"].format(peak=peak, t=s.peak_at, ok=THRESHOLDS["peak_ok"])]
           if peak is not None and s.peak_at is not None else [])
    return _claim("fig3_4", ours, v, why)


def claim_fig5(s: SettingNumbers) -> Claim:
    e = s.e2
    return _claim("fig5", CELLS["fig5_ours"].format(**e),
                  rule_e2(e["ideal"], e["disturbance"], e["uncertainty"]),
                  [CELLS["fig5_why"].format(dd=e["disturbance"] - e["ideal"],
                                            du=e["uncertainty"] - e["ideal"])])


def claim_fig6_7(s: SettingNumbers) -> Claim:
    sit = s.situations
    i = {k: sit[k].ise_q for k in SITUATIONS}
    v = rule_robust(i["ideal"], i["disturbance"], i["uncertainty"])
    why = [CELLS["fig6_7_div"].format(situation=k, t=sit[k].diverged_at)
           for k in SITUATIONS if sit[k].diverged]
    if not why and i["ideal"]:
        why = [CELLS["fig6_7_worse"].format(
            factor=max(i["disturbance"], i["uncertainty"]) / i["ideal"])]
    return _claim("fig6_7", CELLS["fig6_7_ours"].format(**{k: fmt(x) for k, x in i.items()}),
                  v, why)


def claim_fig8(s: SettingNumbers) -> Claim:
    dl = s.delays
    isd = [dl[d].ise_q for d in FIG8_DELAYS]
    why = [CELLS["fig8_div"].format(d=d, t=dl[d].diverged_at)
           for d in FIG8_DELAYS if dl[d].diverged]
    if not why:
        why = [CELLS["fig8_order"].format(a=a, b=b)
               for (a, x), (b, y) in itertools.pairwise(zip(FIG8_DELAYS, isd, strict=True))
               if not x < y][:1]
    return _claim("fig8", CELLS["fig8_ours"].format(ises=", ".join(fmt(x) for x in isd)),
                  rule_delays(isd), why)


def claim_sec4_hgp(s: SettingNumbers) -> Claim:
    m = s.ideal.methods
    h, pr = m["hgp"], m["proposed"]
    why = [] if h.diverged else [CELLS["sec4_hgp_conv"].format(theta=s.ideal.theta)]
    why += diverged_names(m, ("hgp", "proposed"))
    return _claim("sec4_hgp", CELLS["sec4_ours"].format(theta=s.ideal.theta, hgp=h.status(),
                                                        proposed=pr.status()),
                  rule_hgp_fails(h.diverged, pr.diverged), why)


def claim_table1_torque(s: SettingNumbers) -> Claim:
    c = s.compare.methods
    ip, inn = c["proposed"].ise_q, c["no_torque"].ise_q
    v = rule_torque_helps(ip, inn)
    share = ise_ratio(ip, inn)
    ours = (CELLS["torque_ours_pct"].format(proposed=fmt(ip), no_torque=fmt(inn),
                                            pct=100 * share) if v == REPRODUCED else
            CELLS["torque_ours"].format(proposed=fmt(ip), no_torque=fmt(inn)))
    why = diverged_names(c, ("proposed", "no_torque"))
    if not why and share is not None:
        why = [CELLS["torque_share"].format(pct=100 * share)]
    return _claim("table1_torque", ours, v, why)


def claim_table1_ratio(s: SettingNumbers, fair: Sequence[FairRow] | None) -> Claim:
    c = s.compare.methods
    ratio = ise_ratio(c["proposed"].ise_q, c["hgp"].ise_q)
    if ratio is None:
        ours = CELLS["ratio_ours_div"].format(proposed=fmt(c["proposed"].ise_q),
                                              hgp=fmt(c["hgp"].ise_q))
        return _claim("table1_ratio", ours, rule_ratio(ratio),
                      diverged_names(c, ("proposed", "hgp")))
    why = [CELLS["ratio_theta"].format(theta=s.compare.theta)]
    # the fair comparison ran the printed reading only
    pair = (fair_pair(fair, s.gravity, s.compare.delay)
            if fair is not None and s.variant == "printed" else None)
    if pair is not None:
        fp, fh = pair
        why.append(CELLS["ratio_fair"].format(d=s.compare.delay, kp=fp.best_gain,
                                              th=fh.best_gain,
                                              pct=100 * fp.best_ise / fh.best_ise))
    return _claim("table1_ratio", CELLS["ratio_ours"].format(pct=100 * ratio),
                  rule_ratio(ratio), why)


def claim_table1_abs(s: SettingNumbers) -> Claim:
    ip = s.compare.methods["proposed"].ise_q
    why = (diverged_names(s.compare.methods, ("proposed",)) if ip is None else
           [CELLS["abs_factor"].format(factor=ip / PAPER_TABLE1["proposed"])])
    return _claim("table1_abs", fmt(ip), rule_absolute(ip), why)


def claim_table1_baselines(s: SettingNumbers, fair: Sequence[FairRow] | None) -> Claim:
    c, bl = s.compare.methods, s.compare.baselines
    ip = c["proposed"].ise_q
    ours = CELLS["baselines_ours"].format(proposed=c["proposed"].status(), items=", ".join(
        CELLS["baseline_item"].format(method=m, status=x.status()) for m, x in bl.items()))
    why = diverged_names(c, ("proposed",))
    best = best_baseline(bl)
    if ip is not None and best is not None and best[1] < ip:
        why.append(CELLS["baselines_best"].format(method=best[0], pct=100 * best[1] / ip,
                                                  factor=ip / best[1]))
    bi = best_baseline(s.ideal.baselines)
    if bi is not None:
        why.append(CELLS["baselines_ideal"].format(
            d=s.ideal.delay, Kp=s.ideal.Kp, proposed=s.ideal.methods["proposed"].status(),
            method=bi[0], best=fmt(bi[1])))
    if fair is not None and s.variant == "printed":  # the fair comparison's reading
        won, lost = fair_wins(fair, s.gravity)
        if won or lost:
            why.append(CELLS["baselines_fair"].format(text=fair_sentence(won, lost)))
    return _claim("table1_baselines", ours, rule_beats_baselines(ip, ise_of(bl)), why)


def claims(s: SettingNumbers, tuned: TunedResult | None = None,
           fair: Sequence[FairRow] | None = None) -> list[Claim]:
    """The paper's claims at one setting, in the plan's order, with our numbers and verdicts.

    ``tuned`` (this gravity's gain search, with phi) and ``fair`` (the fair
    comparison) only add facts to the "why" of a claim short of reproduced.
    """
    return [claim_fig2(s, tuned), claim_fig3_4(s), claim_fig5(s), claim_fig6_7(s),
            claim_fig8(s), claim_sec4_hgp(s), claim_table1_torque(s),
            claim_table1_ratio(s, fair), claim_table1_abs(s), claim_table1_baselines(s, fair)]


def tally(claim_sets: Mapping[Setting, list[Claim]]) -> dict[Setting, tuple[int, int, int]]:
    """(reproduced, partly, total) per setting."""
    return {k: (sum(c.verdict == REPRODUCED for c in cl),
                sum(c.verdict == PARTLY for c in cl), len(cl))
            for k, cl in claim_sets.items()}
