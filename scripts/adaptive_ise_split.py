"""ISE of twin and adaptive on ``hard`` over [0, d], [d, 2d] and [2d, T], nominal and exact
model; when adaptive's 1 s ISE first falls to twice the exact-model twin's mean rate.

``python scripts/adaptive_ise_split.py [KEY=VALUE ...]`` (numeric overrides, e.g.
``channel.delay=4``).
"""
import sys

import numpy as np

from telerecon.config import load_scenario
from telerecon.engine import observe, simulate_remote

ov = {"local.methods": ["twin", "adaptive"]}
for a in sys.argv[1:]:
    k, v = a.split("=")
    ov[k] = float(v)
exact = {"nominal.m_a": 1.0, "nominal.m_b": 0.5, "nominal.l_a": 0.5, "nominal.l_b": 0.5}
res = {}
for tag, extra in (("nominal", {}), ("exact", exact)):
    cfg = load_scenario("hard", {**ov, **extra}).config
    r = simulate_remote(cfg)
    out = observe(cfg, r)
    dt, D = cfg.sim.dt, cfg.delay_steps
    for m in out.x1:
        e2 = ((r.q - out.x1[m]) ** 2).sum(1) * dt
        res[tag, m] = e2
        print(f"{tag:8s} {m:9s} ISE [0,d] {e2[:D].sum():.3g}  [d,2d] {e2[D:2 * D].sum():.3g}  "
              f"[2d,T] {e2[2 * D:].sum():.3g}  total {e2.sum():.3g}")
floor = res["exact", "twin"][2 * D:].sum() / (len(e2) - 2 * D) * 1000  # per second
w = np.convolve(res["nominal", "adaptive"], np.ones(1000), "valid")  # ISE over [t, t + 1 s]
k = np.flatnonzero(w <= 2 * floor)
k = k[k >= D]
if len(k):
    print(f"floor rate (exact-model twin, t >= 2d) {floor:.3g} per s; adaptive's 1 s ISE "
          f"first <= 2x that at t = {k[0] * dt:.2f} s, "
          f"{k[0] * dt - cfg.channel.delay:.2f} s after the first arrival")
else:
    print("adaptive's 1 s ISE never falls to twice the floor's rate")
