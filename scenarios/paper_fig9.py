"""Fig. 9 and Table 1 of Shen & Jin (2024): three methods at d = 1 s, Kp = 1, beside the
naive baselines (hold, extrapolate, extrapolate2), which the paper does not show.

    python -m telerecon.scenarios.paper_fig9 [--spawn | --save FILE.rrd | --serve | --headless]
                                             [--set sim.gravity=0 ...]
"""

import telerecon as tr
from telerecon.local.registry import BASELINES

TABLE1 = {"proposed": 0.2655, "no_torque": 0.6250, "hgp": 0.3099}  # the paper's ISE


def main() -> None:
    args, overrides = tr.script_args(__doc__)
    # d = 1 s and Kp = 1 for all three methods; the high-gain predictor's theta is ours (0.3).
    # A --set local.methods=... chooses the rows.
    sc = tr.scenario("compare", {"channel.delay": 1.0, "local.Kp": 1.0,
                                 "local.methods": [*TABLE1, *BASELINES], **overrides},
                     name="paper_fig9")
    res = tr.run(sc, viewer=tr.viewer_from_args(args, sc.name))[0]
    hgp = res.metrics.get("hgp", {}).get("ise_q")  # the % column needs hgp in the run
    print(f"{'method':<12} {'paper ISE':>10} {'ours':>10} {'% of hgp':>9}")
    for name in res.config.local.methods:
        m, paper = res.metrics[name], TABLE1.get(name)
        ours = "diverged" if m["diverged"] else f"{m['ise_q']:.4f}"
        pct = f"{100 * m['ise_q'] / hgp:.0f} %" if hgp and m["ise_q"] is not None else "-"
        print(f"{name:<12} {'-' if paper is None else f'{paper:.4f}':>10} {ours:>10} {pct:>9}")
    print(f"(g = {res.config.sim.gravity:g}; the paper's figures are closer to g = 0)")


if __name__ == "__main__":
    main()
