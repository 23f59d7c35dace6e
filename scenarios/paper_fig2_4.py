"""Figs. 2-4 of Shen & Jin (2024): torque estimate and state reconstruction, d = 2 s.

    python -m telerecon.scenarios.paper_fig2_4 [--spawn | --save FILE.rrd | --serve | --headless]
                                               [--set sim.gravity=0 ...]
"""

import telerecon as tr

# Section 4: the two-link arm, q(0) = [0.1, 0.1], PD 30/10, the printed SMDO gains,
# d = 2 s, Kp = 20, alpha = 0.4.  sim.gravity is what the paper writes (9.81).
PAPER = {"sim.T": 100.0, "controller.kp": 30.0, "controller.kd": 10.0,
         "smdo.lambda1": 0.3, "smdo.lambda2": 0.3, "smdo.lambda3": 0.3, "smdo.lambda4": 0.5,
         "smdo.lambda5": 0.5, "smdo.k": 0.1, "channel.delay": 2.0, "local.Kp": 20.0,
         "local.alpha": 0.4, "local.methods": ["proposed"]}


def main() -> None:
    args, overrides = tr.script_args(__doc__)
    sc = tr.scenario(tr.Config(), {**PAPER, **overrides}, name="paper_fig2_4")
    res = tr.run(sc, viewer=tr.viewer_from_args(args, sc.name))[0]
    m, s = res.metrics["proposed"], res.metrics["smdo"]
    print(f"Fig. 2  torque error rms(tau - tau_hat)/rms(tau) per joint: "
          f"{', '.join(f'{v:.3f}' for v in s['tau_rel_rmse'])}")
    if m["diverged"]:
        print(f"Figs. 3-4  the reconstruction diverged at t = {m['diverged_at']:.2f} s")
    else:
        peak = "-" if m["peak_q_err"] is None else f"{m['peak_q_err']:.4f} rad"  # T < 2d: none
        print(f"Figs. 3-4  ISE of q {m['ise_q']:.4f}, of qd {m['ise_qd']:.4f}; "
              f"peak |q - x1| after 2d {peak}")


if __name__ == "__main__":
    main()
