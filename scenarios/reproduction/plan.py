"""The reproduction report's plan and its words: the other modules of this package run it.

The plan is which experiments run (presets, settings, search budgets), the
paper's printed values, each claim's text and rule thresholds, and the text
template.  Every sentence that states a result is a template here that only
interpolates numbers and verdicts the report computed; which template applies
is decided by the report's rule functions from those numbers.
"""

import numpy as np

from telerecon.local.registry import BASELINES, PAPER

# ------------------------------------------------------------------ the plan

#: the two things the paper leaves open, swept: ``sim.gravity`` and ``smdo.variant``
GRAVITY = (9.81, 0.0)
VARIANTS = ("printed", "k_scaled")
#: presets run at every setting (gravity x variant)
SETTING_PRESETS = ("ideal", "disturbance", "uncertainty", "compare", "delays")
#: Figs. 5-7 show only the proposed observer
PROPOSED_ONLY = ("disturbance", "uncertainty")
#: the three situations of Figs. 5-7 (presets)
SITUATIONS = ("ideal", "disturbance", "uncertainty")
#: the delays preset's cases (Fig. 8)
FIG8_DELAYS = (1.0, 2.0, 3.0)
#: presets rerun with the tuned SMDO gains
TUNED_PRESETS = ("ideal", "compare")
#: the methods each setting preset runs: the baselines beside every observer shown
SETTING_METHODS = {"ideal": (*PAPER, *BASELINES), "compare": (*PAPER, *BASELINES),
                   "disturbance": ("proposed", *BASELINES),
                   "uncertainty": ("proposed", *BASELINES),
                   "delays": ("proposed", *BASELINES)}
#: the baseline drawn dotted beside the proposed observer in Figs. 6-8, where all three
#: would bury the figure (Figs. 3, 4 and 9 draw every baseline)
FIG_BASELINE = "extrapolate"

# The search budgets (sections "Tuned gains" and "A fair comparison").
SMDO_GRID = {"lambda1": [0.3, 1.0, 3.0, 10.0], "lambda3": [0.3, 3.0, 30.0, 300.0, 3000.0],
             "lambda4": [0.5, 5.0, 50.0, 500.0]}
KP_BUDGET = [round(float(v), 4) for v in np.logspace(-1, 2, 10)]
THETA_BUDGET = [round(float(v), 4) for v in np.logspace(-1.5, 0.5, 10)]
FAIR_DELAYS = (0.5, 1.0, 2.0, 3.0)
#: the baselines against a faster reference: joint b's omega_b (rad/s) on the compare
#: preset (d = 1 s, Kp = 1, printed SMDO); the paper's is 0.2
SPEED_OMEGAS = (0.2, 0.5, 1.0, 2.0, 4.0)

# ------------------------------------------------------------------ the paper

#: Table 1's ISE of eps1, by method name (telerecon.local.registry.PAPER)
PAPER_TABLE1 = {"proposed": 0.2655, "no_torque": 0.6250, "hgp": 0.3099}
LABELS = {"proposed": "proposed", "no_torque": "without torque estimation",
          "hgp": "high-gain predictor", "hold": "hold (no observer)",
          "extrapolate": "constant-velocity extrapolation",
          "extrapolate2": "constant-acceleration extrapolation"}

# ------------------------------------------------------------------ the claims

#: each rule's thresholds; the rule texts below quote them
THRESHOLDS = {
    "tau_ok": 0.1,          # Fig. 2: settled rms(tau - tau_hat)/rms(tau)
    "tau_partly": 0.3,
    "peak_ok": 0.05,        # Figs. 3-4: peak |e1| after 2d (rad)
    "ise_factor": 2.0,      # Figs. 6-7: ISE within this factor of the ideal one
    "ratio_lo": 0.76,       # Table 1: proposed / hgp ISE (the paper's 86 % +- 10 points)
    "ratio_hi": 0.96,
    "abs_ok": 0.25,         # Table 1: proposed ISE within 25 % of 0.2655 ...
    "abs_partly": 3.0,      # ... or within a factor 3: partly
}

#: the paper's claims, in report order: where, what, what the paper shows, the rule
CLAIMS = {
    "fig2": {"figure": "Fig. 2", "claim": "the estimates tau_hat coincide with tau",
             "paper": "coincide (visual)",
             "rule": "< {tau_ok:g} reproduced, < {tau_partly:g} partly"},
    "fig3_4": {"figure": "Figs. 3-4", "claim": "x1, x2 are in correspondence with q1, q2 "
               "(d = 2 s, Kp = 20)", "paper": "close tracking (visual)",
               "rule": "converges with peak |e1| < {peak_ok:g} rad after 2d; converges: partly"},
    "fig5": {"figure": "Fig. 5", "claim": "e2 is more sensitive to disturbances than to "
             "model uncertainties", "paper": "visual",
             "rule": "disturbance raises rms e2 more than uncertainty does"},
    "fig6_7": {"figure": "Figs. 6-7", "claim": "the state is reconstructed precisely under "
               "disturbance and under model uncertainty", "paper": "visual",
               "rule": "both converge within {ise_factor:g}x the ideal ISE; both converge: "
                       "partly"},
    "fig8": {"figure": "Fig. 8", "claim": "the error grows with the delay (d = 1, 2, 3 s)",
             "paper": "visual", "rule": "all converge and the ISE increases with d"},
    "sec4_hgp": {"figure": "Sec. 4", "claim": "at d = 2 s, Kp = 20 the high-gain predictor "
                 "does not converge and the proposed observer does", "paper": "stated",
                 "rule": "hgp diverges and proposed converges"},
    "table1_torque": {"figure": "Table 1", "claim": "torque estimation improves the estimate",
                      "paper": "0.2655 vs 0.6250 (42 %)",
                      "rule": "proposed ISE < no_torque ISE"},
    "table1_ratio": {"figure": "Table 1", "claim": "the proposed ISE is 14 % below the "
                     "high-gain predictor's", "paper": "86 %",
                     "rule": "{ratio_lo_pct:.0f}-{ratio_hi_pct:.0f} % reproduced, < 100 % partly"},
    "table1_abs": {"figure": "Table 1", "claim": "proposed ISE 0.2655 (absolute)",
                   "paper": "0.2655",
                   "rule": "within {abs_ok_pct:.0f} %; within {abs_partly:g}x partly"},
    "table1_baselines": {"figure": "Table 1", "claim": "the proposed observer beats the naive "
                         "baselines (hold, extrapolate, extrapolate2)",
                         "paper": "not tested (implied by proposing it)",
                         "rule": "proposed ISE below every baseline's (a diverged baseline is "
                                 "beaten); below hold's (no observer) only: partly"},
}

# ------------------------------------------------------------------ the template

#: the figures, in report order: file name and title ({placeholders} from the configs)
FIGURES = {
    "fig2_torque.png": "Fig. 2: input torque tau and its estimate tau_hat (ideal, d = {d:g} s)",
    "fig3_angles.png": "Fig. 3: joint angles q and the reconstruction x1 (proposed and the "
                       "baselines, d = {d:g} s, Kp = {Kp:g})",
    "fig4_velocities.png": "Fig. 4: joint velocities qd and the reconstruction x2 (proposed "
                           "and the baselines)",
    "fig5_e2.png": "Fig. 5: torque-estimate error e2 = eta - eta_hat in three situations",
    "fig6_eps1.png": "Fig. 6: angle error eps1 in three situations (proposed; dotted: "
                     "{baseline})",
    "fig7_eps2.png": "Fig. 7: velocity error eps2 in three situations (proposed; dotted: "
                     "{baseline})",
    "fig8_delays.png": "Fig. 8: angle error eps1 at d = {delays} s (proposed, Kp = {Kp:g}; "
                       "dotted: {baseline})",
    "fig9_methods.png": "Fig. 9: angle error eps1 of the three methods and the naive "
                        "baselines (d = {compare_d:g} s, Kp = {compare_Kp:g})",
}
TUNED_FIGURE = "Fig. 2 with tuned SMDO gains (ideal, d = {d:g} s)"

#: "ours" and "why" cells of the claims table; {placeholders} are computed numbers
CELLS = {
    "fig2_ours": "rms(tau - tau_hat)/rms(tau) = {rel}",
    "fig2_lag": "the torque estimate lags: settled error {rel:.3f}, above {ok:g}",
    "fig2_rate": "the sgn term moves etahat at most {rate:g} per second, below the measured "
                 "phi = {phi:.3g}",
    "fig2_tuned": "the gain search reaches {tuned:.3f} (see Tuned gains)",
    "diverged_at": "diverged at t = {t:.1f} s",
    "fig3_4_ours": "ISE {ise}, peak |e1| after 2d {peak} rad",
    "fig3_4_peak": "peak |e1| {peak:.3f} rad at t = {t:.1f} s, above {ok:g} rad",
    "fig5_ours": "rms e2 after 2d: ideal {ideal:.3g}, disturbance {disturbance:.3g}, "
                 "uncertainty {uncertainty:.3g}",
    "fig5_why": "rms e2 changes by {dd:+.3g} with the disturbance and by {du:+.3g} with the "
                "model uncertainty",
    "fig6_7_ours": "ISE ideal {ideal}, disturbance {disturbance}, uncertainty {uncertainty}",
    "fig6_7_div": "{situation} diverged at t = {t:.1f} s",
    "fig6_7_worse": "the larger ISE is {factor:.2f}x the ideal one",
    "fig8_ours": "ISE {ises}",
    "fig8_div": "d = {d:g} s diverged at t = {t:.1f} s",
    "fig8_order": "the ISE does not increase from d = {a:g} s to d = {b:g} s",
    "sec4_ours": "hgp (theta = {theta:g}) {hgp}; proposed {proposed}",
    "sec4_hgp_conv": "our high-gain predictor converges at theta = {theta:g} (the paper "
                     "prints neither the predictor nor its theta)",
    "method_div": "{method} diverged at t = {t:.1f} s",
    "torque_ours": "{proposed} vs {no_torque}",
    "torque_ours_pct": "{proposed} vs {no_torque} ({pct:.0f} %)",
    "torque_share": "the proposed ISE is {pct:.0f} % of the one without torque estimation",
    "ratio_ours": "{pct:.0f} %",
    "ratio_ours_div": "proposed {proposed}, hgp {hgp}",
    "ratio_theta": "at theta = {theta:g} (the paper prints none)",
    "ratio_fair": "with each method's best gain from the fair budget at d = {d:g} s "
                  "(Kp = {kp:g}, theta = {th:g}) the ratio is {pct:.0f} %",
    "abs_factor": "{factor:.2g}x the paper's value",
    "baselines_ours": "proposed {proposed}; {items}",
    "baseline_item": "{method} {status}",
    "baselines_best": "{method}'s ISE is {pct:.0f} % of the proposed one ({factor:.2g}x lower)",
    "baselines_ideal": "in the ideal run (d = {d:g} s, Kp = {Kp:g}) proposed {proposed}, "
                       "{method} {best}",
    "baselines_fair": "fair budget: {text}",
}

TEXT = {
    "title": "# Reproduction of Shen & Jin (2024), Section 4\n",
    "generated": "Generated by `{command}` on {date} in {elapsed:.0f} s (mujoco {mujoco}, "
                 "numpy {numpy}, Python {python}, {machine}). Every number below comes from the "
                 "presets in `scenarios/presets/` with the overrides named beside it; "
                 "`reproduction.json` lists them all, and `telerecon run PRESET --set ... "
                 "--json` gives each again.",
    "base": "\n**Overrides applied to every run:** `{base}`.",
    "swept": "\nTwo things the paper leaves open are swept here:\n\n"
             "* **gravity**: `sim.gravity = 9.81`, the arm in a vertical plane as the paper "
             "writes it, or `0`, the same arm in a horizontal plane;\n"
             "* **the SMDO's etahat equation**: `printed` (eq. 6) or `k_scaled` (k times "
             "eq. 6, the reading eq. 9 implies).\n",
    "headline": "## What holds and what does not\n",
    "setting": "g = {g:g}, SMDO {variant}",
    "tally_cell": "{n} of {total}",
    "best_one": "\nThe setting with the most claims reproduced is **{setting}** ({n} of "
                "{total}).",
    "best_tie": "\nThe settings with the most claims reproduced ({n} of {total} each) are "
                "{settings}.",
    "by_gravity": "* **g = {g:g}:** {facts}.",
    "paper_setting": "in the ideal run (Figs. 3-4; d = {d:g} s, Kp = {Kp:g}) the proposed "
                     "observer {statuses}",
    "status_div": "diverges at t = {t:.1f} s with the {variant} SMDO",
    "status_conv": "converges with the {variant} SMDO (ISE {ise})",
    "claims_count": "claims reproduced: {items}",
    "claims_item": "{n} of {total} ({partly} partly) with the {variant} SMDO",
    "lag": "the torque estimate lags: its settled rms(tau - tau_hat)/rms(tau) is {items}, "
           "above Fig. 2's {ok:g}",
    "lag_below": " (below it: {items})",
    "rel_item": "{rel:.3f} with the {variant} SMDO",
    "hgp_share": "in the compare run (Table 1; d = {d:g} s, Kp = {Kp:g}, theta = {theta:g}) "
                 "the proposed ISE as a share of the high-gain predictor's is {items}",
    "pct_item": "{pct:.0f} % with the {variant} SMDO",
    "undefined_item": "undefined with the {variant} SMDO ({who} diverged)",
    "hgp_fair": "with each method's best gain from the fair budget at d = {d:g} s (printed "
                "SMDO) it is {pct:.0f} % (Kp = {kp:g}, theta = {th:g})",
    "bl_fact": "against the naive baselines in the compare run (d = {d:g} s, Kp = {Kp:g}) the "
               "proposed observer {items}",
    "bl_beats": "beats all three with the {variant} SMDO",
    "bl_loses": "loses to {who} with the {variant} SMDO ({best}: ISE {ise}, {factor:.2g}x "
                "below the proposed {prop})",
    "bl_diverges": "diverges at t = {t:.1f} s with the {variant} SMDO while {who} stay bounded",
    "baselines": "## The naive baselines\n\nThree methods that use no model, no torque "
                 "estimate and no gain (`local/baselines.py`), each reading only the newest "
                 "sample and its age a: **hold** shows q(t - a) as it arrived, what an "
                 "operator sees with no observer; **extrapolate** adds a qd(t - a), constant "
                 "velocity over the age; **extrapolate2** adds a^2/2 times the acceleration "
                 "from the velocities of the last two distinct samples. They read neither "
                 "the SMDO nor the nominal model, so the SMDO reading does not change them. "
                 "Each cell is the ISE of eps1, or when the error passed pi. The verdict is "
                 "the claim \"the proposed observer beats the naive baselines\" on the "
                 "compare run (Table 1).\n",
    "bl_run": "{run} (d = {d:g} s, Kp = {Kp:g})",
    "bl_why": "\n**Why constant velocity does so well here.** Extrapolating at constant "
              "velocity errs by the integral of (t - s) qdd(s) over the sample's age a, at "
              "most a^2/2 max|qdd|: it is small when the motion is smooth and slow over one "
              "delay. The proposed observer instead integrates its nominal model over the "
              "delay, driven by the torque estimate of t - d, and its error is what that "
              "costs: the torque estimate's own error, and a torque held from t - d while "
              "the PD reacts to the motion within the delay. The numbers of the compare "
              "run, for t >= 2d:\n",
    "bl_why_g": "* **g = {g:g}:** the arm's rms acceleration is {acc:.3g} rad/s^2, so a^2/2 "
                "rms qdd = {bound:.3g} rad at a = {d:g} s. The rms angle error is {ex} rad "
                "for extrapolate and {prop}. The settled torque error rms(tau - "
                "tau_hat)/rms(tau) is {rel} with the printed gains.",
    "bl_prop": "{rms:.3g} rad for the proposed observer",
    "bl_div": "the proposed observer diverged",
    "bl_tuned": " With the searched SMDO gains (see Tuned gains; torque error {rel:.3f}) "
                "{prop}, against {best}'s {ise}: ",
    "bl_tuned_ise": "the proposed ISE is {ise}",
    "bl_tuned_div": "the proposed observer diverges at t = {t:.1f} s",
    "bl_tuned_gap": "a better torque estimate does not close the gap.",
    "bl_tuned_closes": "with a better torque estimate the proposed observer beats it.",
    "bl_fair": "* **g = {g:g}, fair budget (printed SMDO):** {text} (see A fair comparison).",
    "fair_won_some": "the proposed observer at its best Kp beats every baseline at {won} and not "
                 "at {lost}",
    "fair_lost_all": "a baseline beats the proposed observer at its best Kp at every delay "
                 "tried ({lost})",
    "fair_won_all": "the proposed observer at its best Kp beats every baseline at every delay "
                "tried ({won})",
    "speed": "\n### A faster reference\n\nThe paper's reference moves joint b as "
             "0.5 sin(0.2 t): a period of 31 s against d = 1 s. Here omega_b runs from "
             "{omegas} rad/s on the compare run (d = {d:g} s, Kp = {Kp:g}, printed SMDO); each "
             "cell is the ISE of eps1.\n",
    "speed_g": "\n#### g = {g:g}\n",
    "speed_fact": "* **g = {g:g}:** the proposed observer beats every baseline at {won}; "
                  "some method of the paper does at {paper_won}; a baseline has the lowest "
                  "ISE of all at {bl_best}.",
    "omegas": "omega_b = {items} rad/s",
    "no_omega": "no omega_b tried",
    "table1": "## Table 1: ISE of eps1 (d = {d:g} s, Kp = {Kp:g})\n",
    "table1_note": "\n% is relative to the high-gain predictor, as in the paper; the paper "
                   "has no baselines. Our predictor "
                   "is the spec's single-stage predictor with theta = {theta} (the paper "
                   "prints neither the predictor nor its gain). Command: `telerecon run "
                   "compare --set sim.gravity=G --set smdo.variant=V`.\n",
    "claims": "## The claims, setting by setting\n\nVerdicts follow the rule in each row, "
              "applied to the numbers beside it; the last column gives the computed facts "
              "behind a verdict short of reproduced.\n",
    "claims_setting": "### g = {g:g}, SMDO {variant}\n",
    "figures": "## Figures\n\nEach figure is a 2 x 2 grid: columns g = 9.81 and g = 0, rows "
               "the printed and the k-scaled SMDO. Joint a is solid, joint b dashed. The y "
               "range is set by the 0.5-99.5 percentiles so a diverging trace does not "
               "flatten the rest. Figs. 3, 4 and 9 draw the naive baselines beside the "
               "observers, Figs. 6-8 the constant-velocity one, dotted; Figs. 2 and 5 show "
               "the SMDO, which the baselines do not use.\n",
    "tuned": "## Tuned gains\n",
    "tuned_lag": "With the printed gains the settled torque error rms(tau - tau_hat)/rms(tau) "
                 "is above Fig. 2's {ok:g} at {items}.",
    "setting_rel": "g = {g:g} with the {variant} SMDO ({rel:.3f})",
    "tuned_nolag": "With the printed gains the settled torque error rms(tau - tau_hat)/rms(tau) "
                   "is below Fig. 2's {ok:g} at every setting.",
    "tuned_grid": " A grid search over l1 = l2 in {l1}, l3 in {l3}, l4 in {l4} (l5 = {l5:g}, "
                  "k = {k:g}), for both readings ({evaluated} settings per gravity value), "
                  "minimises the largest per-joint rms(tau - tau_hat)/rms(tau) over t >= 2d on "
                  "the ideal run.\n",
    "theorem1": "\n**Theorem 1.** It asks l1 and l3 to be large relative to phi, Assumption "
                "2's bound on |d/dt eta + k l5 eta|. We measure phi from the true eta of the "
                "ideal run for t >= 2 s and give its maximum and its 99th percentile: a jump "
                "of tau at one instant, where Assumption 2's bounded derivative fails, sets "
                "the maximum but not the percentile. The maximum is at {max_at}. The sgn "
                "term lets etahat move at most l3 per second (printed reading) or k l3 "
                "(k_scaled), and the usual super-twisting condition asks that rate to exceed "
                "phi.\n",
    "max_at": "t = {t:.1f} s for g = {g:g}",
    "max_at_ramp": "t = {t:.1f} s for g = {g:g} (where the reference's ramp ends)",
    "theorem1_g": "* **g = {g:g}:** phi = {phi:.3g}. The printed gains allow {rate_p:g} "
                  "(printed) or {rate_k:g} (k_scaled): {sides}. The tuned gains ({variant}, "
                  "l3 = {l3:g}) allow {rate_t:.3g}. The settled torque error is {printed:.3f} "
                  "with the printed gains and {tuned:.3f} tuned.",
    "side": "{variant} {side} phi",
    "theorem1_end": "\nThe rate exceeds phi with the printed gains at {printed_ok} and with the "
                    "tuned gains at {tuned_ok}. The settled torque error is below Fig. 2's "
                    "{ok:g} with the printed gains at {printed_small} and with the tuned gains "
                    "at {tuned_small}. The printed matrices Q, Omega3 and Omega4 lost their "
                    "signs in extraction, so we do not check their positive definiteness.\n",
    "nowhere": "no setting",
    "fair": "## A fair comparison\n\nEach method gets the same budget of {n} gains: Kp in "
            "{kp} for the two predictive observers, theta in {theta} for the high-gain "
            "predictor. All other settings are the ideal preset's, with the printed SMDO. "
            "Each cell gives the best ISE, its gain, and how many gains converged; the "
            "baselines have no gain, so each ran once.\n",
    "fair_g": "### g = {g:g}\n",
    "fair_cell": "{ise} ({gain} = {best:g}; {converged}/{tried})",
    "fair_none": "diverges at every gain",
    "theorem2": "**Theorem 2.** Its condition d < 2 kappa delta / (3 Kp^2) says the "
                "admissible delay shrinks with Kp squared, so the best Kp should fall as d "
                "grows. The constants cannot be computed from the paper. Here is what the "
                "fair comparison shows:\n",
    "kp_none": "it diverges at every gain and delay tried",
    "kp_max": "the best Kp is the largest tried ({kp:g}) at every delay where it converges, "
              "so within this budget the best Kp does not fall as d grows",
    "kp_falls": "the best Kp falls (or holds) as d grows, the direction the bound asks",
    "kp_none_trend": "the best Kp shows no trend with d",
    "theorem2_kp": "* **g = {g:g}, {label}** ({shown}): {verdict}.",
    "theorem2_share": "* **g = {g:g}, torque estimation at the best gains.** The proposed "
                      "observer's ISE as a share of the ISE without torque estimation is "
                      "{pairs}.",
    "theorem2_table1": " At Table 1's Kp = {Kp:g} (d = {d:g} s, printed SMDO) it is {pct:.0f} %.",
    "made": "## How this was made\n\n* **Command:** `{command}`, which is `make report`.\n"
            "* **Run time:** {elapsed:.0f} s on this machine.\n"
            "* **Configs:** each run's preset and overrides are in `reproduction.json` under "
            "`runs`. `telerecon run PRESET --set KEY=VALUE ... --json` reproduces any of "
            "them.\n",
}
