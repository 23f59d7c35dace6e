"""Figs. 5-7 of Shen & Jin (2024): ideal, disturbance and model uncertainty side by side.

    python -m telerecon.scenarios.paper_fig5_7 [--spawn | --save FILE.rrd | --serve | --headless]
                                               [--set sim.gravity=0 ...]
"""

import telerecon as tr


def main() -> None:
    from telerecon.scenarios.reproduction.results import e2_rms

    args, overrides = tr.script_args(__doc__)
    # The three situations of Section 4, each the ideal run (d = 2 s, Kp = 20) with one
    # change: a uniform disturbance of +-0.02 N m, or the nominal model m_a 0.5, m_b 0.3,
    # l 0.4.
    ideal = tr.scenario("ideal", {"local.methods": ["proposed"], **overrides}).config
    situations = {
        "ideal": ideal,
        "disturbance": tr.scenario(ideal, {"disturbance.amplitude": 0.02}).config,
        "uncertainty": tr.scenario(ideal, {"nominal.m_a": 0.5, "nominal.m_b": 0.3,
                                           "nominal.l_a": 0.4, "nominal.l_b": 0.4}).config,
    }
    viewer = tr.viewer_from_args(args, "paper_fig5_7")
    for res in tr.run(situations, viewer=viewer, name="paper_fig5_7"):
        m = res.metrics["proposed"]
        ise = (f"diverged at t = {m['diverged_at']:.2f} s" if m["diverged"]
               else f"ISE q {m['ise_q']:.4f}, qd {m['ise_qd']:.4f}")
        print(f"{res.label:<12} Fig. 5 rms e2 {e2_rms(res):9.4g}   Figs. 6-7 {ise}")


if __name__ == "__main__":
    main()
