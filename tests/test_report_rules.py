"""The report's claim rules at their boundaries, and its text following the numbers.

In process and fast: the rules and the template get fabricated numbers; one
test runs the real machinery at one setting with a different predictor gain.
"""

from dataclasses import replace

import pytest

from telerecon.engine import RemoteCache
from telerecon.scenarios.reproduction.experiments import (
    Exp,
    Experiments,
    run_name,
    run_setting,
    setting_numbers,
)
from telerecon.scenarios.reproduction.figures import _grid_figure
from telerecon.scenarios.reproduction.plan import CLAIMS, GRAVITY, VARIANTS
from telerecon.scenarios.reproduction.results import (
    FairRow,
    MethodNumbers,
    Motion,
    RunNumbers,
    SettingNumbers,
    SmdoGains,
    SpeedRow,
    TunedGains,
    TunedResult,
    ise_ratio,
)
from telerecon.scenarios.reproduction.rules import (
    NOT_REPRODUCED,
    PARTLY,
    REPRODUCED,
    claims,
    fair_wins,
    rule_absolute,
    rule_beats_baselines,
    rule_delays,
    rule_e2,
    rule_hgp_fails,
    rule_ratio,
    rule_robust,
    rule_torque,
    rule_torque_helps,
    rule_tracking,
)
from telerecon.scenarios.reproduction.text import (
    baselines_text,
    best_text,
    gravity_facts,
    speed_text,
    speed_wins,
    table1_text,
    theorem1_text,
    tuned_text,
)

# ---------------------------------------------------------------------- rules


@pytest.mark.parametrize("rel, want", [(0.0999, REPRODUCED), (0.1, PARTLY), (0.2999, PARTLY),
                                       (0.3, NOT_REPRODUCED), (None, NOT_REPRODUCED)])
def test_rule_torque(rel, want):
    assert rule_torque(rel) == want


@pytest.mark.parametrize("peak, diverged, want", [
    (0.0499, False, REPRODUCED), (0.05, False, PARTLY), (None, False, PARTLY),
    (None, True, NOT_REPRODUCED), (0.01, True, NOT_REPRODUCED)])
def test_rule_tracking(peak, diverged, want):
    assert rule_tracking(peak, diverged) == want


@pytest.mark.parametrize("e, want", [((1.0, 2.0, 1.5), REPRODUCED),
                                     ((1.0, 2.0, 2.0), NOT_REPRODUCED),
                                     ((1.0, 1.5, 2.0), NOT_REPRODUCED)])
def test_rule_e2(e, want):
    assert rule_e2(*e) == want


@pytest.mark.parametrize("i, want", [
    ((1.0, 2.0, 2.0), REPRODUCED), ((1.0, 2.000001, 1.0), PARTLY),
    ((1.0, 1.0, 2.000001), PARTLY), ((1.0, None, 1.0), NOT_REPRODUCED),
    ((None, 1.0, 1.0), NOT_REPRODUCED)])
def test_rule_robust(i, want):
    assert rule_robust(*i) == want


@pytest.mark.parametrize("ises, want", [
    ([1.0, 2.0, 3.0], REPRODUCED), ([1.0, 2.0, 2.0], NOT_REPRODUCED),
    ([1.0, None, 3.0], NOT_REPRODUCED), ([3.0, 2.0, 1.0], NOT_REPRODUCED)])
def test_rule_delays(ises, want):
    assert rule_delays(ises) == want


@pytest.mark.parametrize("hgp, prop, want", [(True, False, REPRODUCED),
                                             (False, False, NOT_REPRODUCED),
                                             (True, True, NOT_REPRODUCED),
                                             (False, True, NOT_REPRODUCED)])
def test_rule_hgp_fails(hgp, prop, want):
    assert rule_hgp_fails(hgp, prop) == want


@pytest.mark.parametrize("p, n, want", [(0.5, 0.6, REPRODUCED), (0.6, 0.6, NOT_REPRODUCED),
                                        (None, 0.6, NOT_REPRODUCED), (0.5, None, NOT_REPRODUCED)])
def test_rule_torque_helps(p, n, want):
    assert rule_torque_helps(p, n) == want


@pytest.mark.parametrize("ratio, want", [
    (0.76, REPRODUCED), (0.7599, PARTLY), (0.96, REPRODUCED), (0.9601, PARTLY),
    (0.9999, PARTLY), (1.0, NOT_REPRODUCED), (None, NOT_REPRODUCED)])
def test_rule_ratio(ratio, want):
    assert rule_ratio(ratio) == want


def test_ise_ratio_is_none_when_either_diverged():
    assert ise_ratio(0.3, 0.4) == pytest.approx(0.75)
    assert ise_ratio(None, 0.4) is None and ise_ratio(0.3, None) is None
    assert ise_ratio(0.3, 0.0) is None


@pytest.mark.parametrize("ise, want", [
    (1.25, REPRODUCED), (0.75, REPRODUCED), (1.2501, PARTLY), (0.7499, PARTLY), (3.0, PARTLY),
    (3.0001, NOT_REPRODUCED), (1 / 3, PARTLY), (0.3333, NOT_REPRODUCED),
    (None, NOT_REPRODUCED)])
def test_rule_absolute(ise, want):
    assert rule_absolute(ise, paper=1.0) == want


@pytest.mark.parametrize("p, bl, want", [
    (0.1, {"hold": 0.5, "extrapolate": 0.1001, "extrapolate2": None}, REPRODUCED),
    (0.1, {"hold": 0.5, "extrapolate": 0.1, "extrapolate2": 0.2}, PARTLY),  # a tie is no win
    (0.1, {"hold": 0.5, "extrapolate": 0.02, "extrapolate2": None}, PARTLY),
    (0.5, {"hold": 0.5, "extrapolate": 0.02}, NOT_REPRODUCED),
    (0.6, {"hold": 0.5, "extrapolate": 0.7}, NOT_REPRODUCED),  # beats one, but not the hold
    (0.1, {"hold": None, "extrapolate": None, "extrapolate2": None}, REPRODUCED),
    (None, {"hold": 0.5}, NOT_REPRODUCED), (0.1, {}, NOT_REPRODUCED)])
def test_rule_beats_baselines(p, bl, want):
    assert rule_beats_baselines(p, bl) == want


def test_rule_absolute_against_the_paper():
    assert rule_absolute(0.2655) == REPRODUCED
    assert rule_absolute(0.0866) == NOT_REPRODUCED  # 0.33x
    assert rule_absolute(0.1147) == PARTLY  # 0.43x


def test_run_names_are_the_old_keys():
    assert run_name(Exp("ideal", 9.81, "printed")) == "ideal/g=9.81,printed"
    assert run_name(Exp("delays", 0.0, "k_scaled", delay=1.0)) == \
        "delays/g=0,k_scaled[channel.delay=1.0]"
    assert run_name(Exp("compare", 0.0, tuned=True)) == "compare_tuned/g=0"


# ---------------------------------------------------------------------- the template


def met(ise=0.1, diverged_at=None, peak=0.01):
    if diverged_at is not None:
        return MethodNumbers(None, True, diverged_at, None)
    return MethodNumbers(ise, False, None, peak)


def ideal_run(**methods):
    """The ideal run (d = 2 s, Kp = 20) of a setting where every claim holds; ``methods``
    replace the paper's methods named."""
    return RunNumbers(2.0, 20.0, 0.3, {"proposed": met(0.19, peak=0.03), "no_torque": met(0.2),
                                       "hgp": met(diverged_at=5.0), **methods},
                      {"hold": met(2.0), "extrapolate": met(0.4),
                       "extrapolate2": met(diverged_at=2.0)})


def compare_run(baselines=None, **methods):
    """The compare run (d = 1 s, Kp = 1) of that setting."""
    return RunNumbers(1.0, 1.0, 0.3, {"proposed": met(0.26), "no_torque": met(0.6),
                                      "hgp": met(0.31), **methods},
                      baselines or {"hold": met(0.5), "extrapolate": met(0.3),
                                    "extrapolate2": met(diverged_at=1.0)})


def fake(g=0.0, v="printed", **kw):
    """A setting's numbers where every claim holds; ``kw`` replaces fields."""
    s = SettingNumbers(
        gravity=g, variant=v, tau_rel=0.05, peak_at=62.0, ideal=ideal_run(),
        compare=compare_run(), smdo=SmdoGains(lambda1=0.3, lambda3=0.3, lambda5=0.5, k=0.1),
        ramp_end=60.0, dt=0.001,
        e2={"ideal": 0.001, "disturbance": 2.0, "uncertainty": 0.002},
        situations={"ideal": met(0.19), "disturbance": met(0.2), "uncertainty": met(0.21)},
        delays={1.0: met(0.04), 2.0: met(0.19), 3.0: met(0.6)},
        motion=Motion(0.012, {"proposed": 0.03, "extrapolate": 0.005}))
    return replace(s, **kw)


def tuned(phi=1.0, rel=0.01, variant="k_scaled", l3=3000.0, phi_at=2.0, runs=None):
    return TunedResult(TunedGains(variant, 10.0, 10.0, l3, 50.0, rel), 160, 0.05,
                       (2 * phi, phi), phi_at,
                       runs or {"ideal": met(0.19), "compare": met(0.26)})


def fair_row(g, d, m, best_ise, best_gain=None, gain=None):
    n = 1 if gain is None else 10
    return FairRow(g, d, m, gain, best_gain, best_ise, n if best_ise is not None else 0, n)


def by_id(cl):
    return {c.id: c for c in cl}


def test_fabricated_setting_reproduces_every_claim():
    cl = claims(fake(), tuned(), [])
    assert [c.id for c in cl] == list(CLAIMS)
    assert all(c.verdict == REPRODUCED and c.reason == "" for c in cl)
    c = by_id(cl)
    assert c["table1_ratio"].ours == "84 %"  # 0.26 / 0.31
    assert c["table1_torque"].ours == "0.26 vs 0.6 (43 %)"


def test_torque_lag_is_stated_only_above_the_threshold_with_its_number():
    assert by_id(claims(fake(tau_rel=0.0999), tuned()))["fig2"].reason == ""
    c = by_id(claims(fake(tau_rel=0.15), tuned(phi=1.0)))["fig2"]
    assert c.verdict == PARTLY
    assert "lags: settled error 0.150, above 0.1" in c.reason
    assert "at most 0.3 per second, below the measured phi = 1" in c.reason
    assert "reaches 0.010" in c.reason
    # the rate is above phi: no word about it
    c = by_id(claims(fake(tau_rel=0.15), tuned(phi=0.2)))["fig2"]
    assert "phi" not in c.reason


def test_reasons_quote_divergence_times():
    s = fake(ideal=ideal_run(proposed=met(diverged_at=8.66), no_torque=met(diverged_at=9.0),
                             hgp=met(2.13)))
    c = by_id(claims(s))
    assert c["fig3_4"].ours == "diverged at t = 8.7 s"
    assert c["sec4_hgp"].verdict == NOT_REPRODUCED
    assert "converges at theta = 0.3" in c["sec4_hgp"].reason
    assert "proposed diverged at t = 8.7 s" in c["sec4_hgp"].reason
    s = fake(delays={1.0: met(0.04), 2.0: met(diverged_at=7.25), 3.0: met(0.6)})
    assert by_id(claims(s))["fig8"].reason == "d = 2 s diverged at t = 7.2 s"
    s = fake(delays={1.0: met(0.04), 2.0: met(0.7), 3.0: met(0.6)})
    assert by_id(claims(s))["fig8"].reason == "the ISE does not increase from d = 2 s to d = 3 s"


def test_the_baselines_claim_follows_the_numbers():
    c = by_id(claims(fake()))["table1_baselines"]
    assert c.verdict == REPRODUCED and c.reason == ""
    assert c.ours == "proposed 0.26; hold 0.5, extrapolate 0.3, extrapolate2 diverged at 1.0 s"
    # extrapolate below the proposed ISE: partly (it still beats the hold), and why
    ideal = replace(ideal_run(), baselines={"hold": met(2.0), "extrapolate": met(0.17)})
    s = fake(compare=compare_run({"hold": met(0.5), "extrapolate": met(0.0235),
                                  "extrapolate2": met(diverged_at=1.0)}), ideal=ideal)
    c = by_id(claims(s))["table1_baselines"]
    assert c.verdict == PARTLY
    assert "extrapolate's ISE is 9 % of the proposed one (11x lower)" in c.reason
    assert "in the ideal run (d = 2 s, Kp = 20) proposed 0.19, extrapolate 0.17" in c.reason
    # the fair comparison says at which delays the best Kp wins
    fair = [fair_row(0.0, d, m, v) for d in (0.5, 1.0, 2.0, 3.0)
            for m, v in (("proposed", 0.1 * d), ("hold", 1.0), ("extrapolate", 0.15),
                         ("extrapolate2", None))]
    assert fair_wins(fair, 0.0) == ([0.5, 1.0], [2.0, 3.0])
    c = by_id(claims(s, fair=fair))["table1_baselines"]
    assert ("fair budget: the proposed observer at its best Kp beats every baseline at "
            "d = 0.5 s and d = 1 s and not at d = 2 s and d = 3 s") in c.reason
    fair = [replace(f, best_ise=1.0) if f.method == "proposed" else f for f in fair]
    c = by_id(claims(s, fair=fair))["table1_baselines"]
    assert ("fair budget: a baseline beats the proposed observer at its best Kp at every "
            "delay tried (d = 0.5 s, d = 1 s, d = 2 s and d = 3 s)") in c.reason
    # and the headline says it per reading
    settings = {(0.0, v): fake(0.0, v) for v in VARIANTS}
    settings[0.0, "k_scaled"] = replace(s, variant="k_scaled")
    cs = {k: claims(x) for k, x in settings.items()}
    text = gravity_facts(0.0, settings, cs, [])
    assert "the proposed observer beats all three with the printed SMDO" in text
    assert ("loses to extrapolate with the k_scaled SMDO (extrapolate: ISE 0.0235, 11x below "
            "the proposed 0.26)") in text


def test_the_baselines_section_and_table1_follow_the_numbers():
    settings = {(g, v): fake(g, v) for g in GRAVITY for v in VARIANTS}
    t1 = table1_text(settings)
    assert "| constant-velocity extrapolation | - | - | 0.3 | 97 % |" in t1
    cs = {k: claims(s) for k, s in settings.items()}
    tu = {g: tuned(runs={"ideal": met(0.19), "compare": met(0.2)}) for g in GRAVITY}
    text = baselines_text(settings, cs, tu, [])
    assert ("| g = 0, SMDO printed | compare (d = 1 s, Kp = 1) | 0.26 | 0.6 | 0.31 | 0.5 | 0.3 "
            "| diverged at 1.0 s | **reproduced** |") in text
    # a^2/2 rms qdd at a = d = 1 s, the measured rms errors, and the tuned run
    assert "rms acceleration is 0.012 rad/s^2, so a^2/2 rms qdd = 0.006 rad at a = 1 s" in text
    assert "0.005 rad for extrapolate and 0.03 rad for the proposed" in text
    assert ("torque error 0.010) the proposed ISE is 0.2, against extrapolate's 0.3: with a "
            "better torque estimate the proposed observer beats it.") in text
    tu = {g: tuned(runs={"ideal": met(0.19), "compare": met(diverged_at=8.2)}) for g in GRAVITY}
    settings[0.0, "printed"].motion.rms_e1.pop("proposed")
    text = baselines_text(settings, cs, tu, [])
    assert ("0.005 rad for extrapolate and the proposed observer diverged. The settled"
            in text)
    assert ("the proposed observer diverges at t = 8.2 s, against extrapolate's 0.3: a better "
            "torque estimate does not close the gap.") in text


def test_the_speed_table_names_where_the_observers_win():
    def rows(g, w, ises):
        return [SpeedRow(g, w, m, v, None if v is not None else 1.0, v is None, 1.0, 1.0)
                for m, v in ises.items()]
    speed = (rows(0.0, 0.2, {"proposed": 0.2, "no_torque": 0.5, "hgp": 0.1, "hold": 0.5,
                             "extrapolate": 0.02, "extrapolate2": None})
             + rows(0.0, 2.0, {"proposed": 2.1, "no_torque": 2.2, "hgp": 1.9, "hold": 2.5,
                               "extrapolate": 3.0, "extrapolate2": None})
             + rows(0.0, 4.0, {"proposed": 0.9, "no_torque": 0.91, "hgp": 0.95, "hold": 3.0,
                               "extrapolate": 23.0, "extrapolate2": None}))
    assert speed_wins(speed, 0.0) == ([2.0, 4.0], [2.0, 4.0], [0.2])
    text = speed_text(speed)
    assert "| 4 | 4 | 0.9 | 0.91 | 0.95 | 3 | 23 | diverged at 1.0 s | proposed |" in text
    assert ("the proposed observer beats every baseline at omega_b = 2 and 4 rad/s; some "
            "method of the paper does at omega_b = 2 and 4 rad/s; a baseline has the lowest "
            "ISE of all at omega_b = 0.2 rad/s.") in text


def test_theta_in_the_claims_and_table1_follows_the_config():
    ideal = replace(ideal_run(hgp=met(0.4)), theta=0.5)
    c = by_id(claims(fake(ideal=ideal)))
    assert c["sec4_hgp"].ours == "hgp (theta = 0.5) 0.4; proposed 0.19"
    assert "theta = 0.5" in c["sec4_hgp"].reason
    settings = {(g, v): fake(g, v) for g in GRAVITY for v in VARIANTS}
    assert "predictor with theta = 0.3 (the paper" in table1_text(settings)
    s = settings[0.0, "printed"]
    settings[0.0, "printed"] = replace(s, compare=replace(s.compare, theta=0.5))
    assert "predictor with theta = 0.3 and 0.5 (the paper" in table1_text(settings)


def test_tally_names_the_setting_with_most_claims_reproduced():
    settings = {(g, v): fake(g, v, tau_rel=0.5) for g in GRAVITY for v in VARIANTS}
    settings[0.0, "k_scaled"] = fake(0.0, "k_scaled", tau_rel=0.05)
    cs = {k: claims(s) for k, s in settings.items()}
    text = best_text(cs)
    n = len(CLAIMS)
    assert f"most claims reproduced is **g = 0, SMDO k_scaled** ({n} of {n})" in text
    assert f"| g = 9.81, SMDO printed | {n - 1} of {n} | 0 of {n} |" in text
    # one number changes, and with it the setting named
    settings[0.0, "k_scaled"] = fake(0.0, "k_scaled", tau_rel=0.05,
                                     compare=compare_run(proposed=met(0.5)))
    settings[9.81, "printed"] = fake(9.81, "printed", tau_rel=0.01)
    cs = {k: claims(s) for k, s in settings.items()}
    assert f"most claims reproduced is **g = 9.81, SMDO printed** ({n} of {n})" in best_text(cs)
    settings[9.81, "k_scaled"] = fake(9.81, "k_scaled", tau_rel=0.01)
    cs = {k: claims(s) for k, s in settings.items()}
    assert ("are **g = 9.81, SMDO printed** and **g = 9.81, SMDO k_scaled**"
            in best_text(cs))


def test_gravity_facts_follow_the_numbers():
    settings = {(0.0, v): fake(0.0, v) for v in VARIANTS}
    cs = {k: claims(s) for k, s in settings.items()}
    text = gravity_facts(0.0, settings, cs, [])
    assert "converges with the printed SMDO (ISE 0.19)" in text
    assert "lags" not in text
    assert "high-gain predictor's is 84 % with the printed SMDO" in text
    settings[0.0, "k_scaled"] = fake(0.0, "k_scaled", tau_rel=0.404, ideal=ideal_run(
        proposed=met(diverged_at=3.14), hgp=met(0.3)))
    cs = {k: claims(s) for k, s in settings.items()}
    text = gravity_facts(0.0, settings, cs, [])
    assert "diverges at t = 3.1 s with the k_scaled SMDO" in text
    assert ("lags: its settled rms(tau - tau_hat)/rms(tau) is 0.404 with the k_scaled SMDO, "
            "above Fig. 2's 0.1 (below it: 0.050 with the printed SMDO)") in text
    n = len(CLAIMS)
    assert (f"{n} of {n} (0 partly) with the printed SMDO, {n - 3} of {n} (0 partly) with the "
            "k_scaled") in text
    fair = [fair_row(0.0, 1.0, "proposed", 0.04, 100.0, "Kp"),
            fair_row(0.0, 1.0, "hgp", 0.06, 0.4084, "hgp_theta")]
    assert "it is 67 % (Kp = 100, theta = 0.4084)" in gravity_facts(0.0, settings, cs, fair)


def test_tuned_and_theorem1_text_follow_the_numbers():
    settings = {(g, v): fake(g, v) for g in GRAVITY for v in VARIANTS}
    settings[9.81, "printed"] = fake(9.81, "printed", tau_rel=0.812, smdo=SmdoGains(
        lambda1=0.3, lambda3=0.3, lambda5=0.7, k=0.2))
    tu = {9.81: tuned(phi=42.7, rel=0.008, phi_at=60.0005),
          0.0: tuned(phi=0.0463, rel=0.005, l3=3.0, phi_at=2.0)}
    text = tuned_text(settings, tu)
    assert "(l5 = 0.7, k = 0.2)" in text
    assert "above Fig. 2's 0.1 at g = 9.81 with the printed SMDO (0.812)." in text
    text = theorem1_text(settings, tu)
    assert "t = 60.0 s for g = 9.81 (where the reference's ramp ends) and t = 2.0 s for g = 0" \
        in text
    # printed rates 0.3 / 0.03 (k = 0.1 at g = 0): above phi only for the printed reading
    assert "exceeds phi with the printed gains at g = 0 (printed) and with the tuned gains " \
        "at g = 9.81 and g = 0" in text
    tu = {9.81: replace(tu[9.81], phi_at=16.1), 0.0: tuned(phi=0.01, rel=0.5, l3=0.05)}
    text = theorem1_text(settings, tu)
    assert "exceeds phi with the printed gains at g = 0 (printed) and g = 0 (k_scaled) and " \
        "with the tuned gains at g = 9.81." in text
    assert "with the tuned gains at g = 9.81. The printed" in text


def test_figures_force_no_backend(tmp_path):
    import matplotlib  # here, not at import: a worker that draws nothing never loads it
    import numpy as np

    before = matplotlib.rcParams._get_backend_or_none()

    def draw(ax, g, v):
        y = np.arange(5.0) * (g + 1)
        ax.plot(y, label=v)
        return [y]

    _grid_figure(tmp_path / "f.png", "t", draw)
    assert (tmp_path / "f.png").stat().st_size > 1000
    assert matplotlib.rcParams._get_backend_or_none() == before


# ---------------------------------------------------------------------- real runs


def test_a_gain_set_through_overrides_changes_the_sentences():
    cache = RemoteCache(keep=8)  # the plant does not depend on theta: simulated once
    out = {}
    for theta in (0.3, 0.5):
        ex = Experiments({"sim.T": 8, "local.hgp_theta": theta}, cache)
        run_setting(ex, 0.0, "printed")
        s = setting_numbers(ex, 0.0, "printed")
        comp = ex.result(Exp("compare", 0.0, "printed"))
        assert comp.config.local.hgp_theta == theta and s.compare.theta == theta
        # the typed numbers are the run's metrics
        assert s.compare.methods["hgp"] == MethodNumbers.of(comp.metrics["hgp"])
        assert s.compare.baselines.keys() == {"hold", "extrapolate", "extrapolate2"}
        ratio = comp.metrics["proposed"]["ise_q"] / comp.metrics["hgp"]["ise_q"]
        c = by_id(claims(s))
        assert c["table1_ratio"].ours == f"{100 * ratio:.0f} %"
        assert c["table1_ratio"].verdict == rule_ratio(ratio)
        assert c["sec4_hgp"].ours.startswith(f"hgp (theta = {theta:g}) ")
        settings = {(0.0, "printed"): s}
        out[theta] = (c, table1_text(settings),
                      gravity_facts(0.0, settings, {(0.0, "printed"): list(c.values())}, []))
    (c3, t3, f3), (c5, t5, f5) = out[0.3], out[0.5]
    assert c3["table1_ratio"].ours != c5["table1_ratio"].ours
    assert c3["sec4_hgp"].ours != c5["sec4_hgp"].ours
    assert "theta = 0.3 (the paper" in t3 and "theta = 0.5 (the paper" in t5
    assert "Kp = 1, theta = 0.5) the proposed ISE" in f5 and f3 != f5
    # the proposed observer does not see theta
    assert c3["fig8"] == c5["fig8"] and c3["fig2"] == c5["fig2"]


def test_the_reports_shared_cache_gives_every_run_the_plant_it_reads():
    """The report runs every experiment through one RemoteCache: a run that differs from an
    earlier one only in what the remote reads (the forward link here) is simulated, not
    replayed, and each equals the same run with no cache, bit for bit."""
    import json

    from telerecon.config import load_scenario
    from telerecon.engine import run_cases, scenario_cases

    cache = RemoteCache(keep=8)
    sources: dict[float, list[str]] = {}
    for fwd in (0.0, 0.5, 0.0):
        base = {"sim.T": 3, "channel.forward.delay": fwd}
        res = Experiments(base, cache).run(Exp("compare", 0.0, "printed"),
                                           {"sim.gravity": 0.0, "smdo.variant": "printed"})
        alone = run_cases(scenario_cases(load_scenario("compare", {
            **base, "sim.gravity": 0.0, "smdo.variant": "printed"})))
        assert [json.dumps(r.metrics) for r in res] == [json.dumps(r.metrics) for r in alone]
        sources.setdefault(fwd, []).append(res[0].remote_source)
    assert sources == {0.0: ["simulated", "memory"], 0.5: ["simulated"]}
