"""A plug-in observer in one file: an open-loop model of the robot, never corrected.

The simplest predictor a user might try: integrate the nominal model from the
initial state, driven by the torque estimate as it arrives, and never look at
the delayed measurements.  Registered as "smith", it runs beside the built-in
methods, in the metrics, the Rerun view and sweeps, with no change to telerecon.

    python -m telerecon.scenarios.plugin_smith [--spawn | --save FILE.rrd | --headless] [--set ...]
    telerecon run compare --set local.plugins=telerecon.scenarios.plugin_smith \
        --set local.methods=proposed,smith
"""

import numpy as np

import telerecon as tr
from telerecon.local import ObserverChunk


class OpenLoopModel:
    """x1' = x2, x2' = Mbar^-1(x1) (tauhat_d - Cbar x2 - Gbar): explicit Euler, no feedback."""

    def __init__(self, cfg, model):
        self.model, self.dt = model, cfg.sim.dt
        self.x1, self.x2 = np.array(cfg.sim.q0, float), np.array(cfg.sim.qd0, float)

    def step(self, received):  # the stage interface: received samples in, estimates out
        n = len(received["valid"])
        x1, x2 = np.empty((n, self.model.n)), np.empty((n, self.model.n))
        tau = np.where(received["valid"][:, None], received["tau_hat"], 0.0)
        for i in range(n):
            x1[i], x2[i] = self.x1, self.x2
            acc = self.model.accel(self.x1, self.x2, tau[i])
            self.x1 = self.x1 + self.dt * self.x2
            self.x2 = self.x2 + self.dt * acc
        return ObserverChunk(x1=x1, x2=x2)


tr.register_observer("smith", OpenLoopModel)


def main() -> None:
    args, overrides = tr.script_args(__doc__)
    sc = tr.scenario("compare", {"sim.gravity": 0.0, "local.methods": ["proposed", "smith"],
                                  **overrides}, name="plugin_smith")
    res = tr.run(sc, viewer=tr.viewer_from_args(args, sc.name))[0]
    for m in ("proposed", "smith"):
        met = res.metrics[m]
        print(f"{m:<9} " + (f"diverged at t = {met['diverged_at']:.2f} s" if met["diverged"]
                            else f"ISE of q {met['ise_q']:.4f}"))


if __name__ == "__main__":
    main()
