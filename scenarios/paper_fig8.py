"""Fig. 8 of Shen & Jin (2024): the angle error at d = 1, 2 and 3 s.

    python -m telerecon.scenarios.paper_fig8 [--spawn | --save FILE.rrd | --serve | --headless]
                                             [--set sim.gravity=0 ...]
"""

import telerecon as tr


def main() -> None:
    args, overrides = tr.script_args(__doc__)
    # The ideal run (Kp = 20) at three delays; the plant is simulated once for all three.
    base = tr.scenario("ideal", {"local.methods": ["proposed"], **overrides})
    delays = {f"d={d:g}": tr.scenario(base, {"channel.delay": d}).config
              for d in (1.0, 2.0, 3.0)}
    for res in tr.run(delays, viewer=tr.viewer_from_args(args, "paper_fig8"),
                      name="paper_fig8"):
        m = res.metrics["proposed"]
        print(f"{res.label:<6} " + (f"diverged at t = {m['diverged_at']:.2f} s" if m["diverged"]
                                    else f"ISE of q {m['ise_q']:.4f} rad^2 s"))
    print("The paper: the error grows with the delay.")


if __name__ == "__main__":
    main()
