"""Figs. 5-7 of Shen & Jin (2024): ideal, disturbance and model uncertainty side by side.

    python scenarios/paper_fig5_7.py [--spawn | --save FILE.rrd | --serve | --headless]
                                     [--set sim.gravity=0 ...]
"""

from scenarios import api
from scenarios.report import e2_rms

args, overrides = api.script_args(__doc__)

# The three situations of Section 4, each the ideal run (d = 2 s, Kp = 20) with one change:
# a uniform disturbance of +-0.02 N m, or the nominal model m_a 0.5, m_b 0.3, l 0.4.
ideal = api.scenario("ideal", {"local.methods": ["proposed"], **overrides}).config
situations = {
    "ideal": ideal,
    "disturbance": api.scenario(ideal, {"disturbance.amplitude": 0.02}).config,
    "uncertainty": api.scenario(ideal, {"nominal.m_a": 0.5, "nominal.m_b": 0.3,
                                        "nominal.l_a": 0.4, "nominal.l_b": 0.4}).config,
}
viewer = api.viewer_from_args(args, "paper_fig5_7")
for res in api.run(situations, viewer=viewer, name="paper_fig5_7"):
    m = res.metrics["proposed"]
    ise = f"diverged at t = {m['diverged_at']:.2f} s" if m["diverged"] else \
        f"ISE q {m['ise_q']:.4f}, qd {m['ise_qd']:.4f}"
    print(f"{res.label:<12} Fig. 5 rms e2 {e2_rms(res):9.4g}   Figs. 6-7 {ise}")
