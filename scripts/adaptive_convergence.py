"""What ``adaptive`` has identified at t = d + 1 s, d + 5 s, d + 20 s and at the end, beside
the remote's true values, and when each parameter stays within 5 % of its truth.

``python scripts/adaptive_convergence.py [PRESET] [KEY=VALUE ...]`` (``hard`` by default;
numeric overrides, e.g. ``channel.delay=4``); prints a Markdown table (docs/BEYOND.md has
it for ``hard`` and ``arm7_hard``).
"""
import sys

import numpy as np

import telerecon as tr

ov: dict = {"local.methods": ["adaptive"]}
args = sys.argv[1:]
preset = args.pop(0) if args and "=" not in args[0] else "hard"
for a in args:
    k, v = a.split("=")
    ov[k] = float(v)
res = tr.run(preset, ov)[0]
cfg = res.config
d, dt, T = cfg.channel.delay, cfg.sim.dt, cfg.sim.T
p = res.local.params["adaptive"]
met = res.metrics["adaptive"]["params"]
truth = np.array(met["true"])
# the values in use at step i (t = i dt); "T" is the last step's
at = [(f"d + {s:g} s", round((d + s) / dt)) for s in (1.0, 5.0, 20.0)
      if round((d + s) / dt) < cfg.steps]
at.append(("T", cfg.steps - 1))
print(f"`{preset}`, d = {d:g} s, T = {T:g} s; ISE q {res.metrics['adaptive']['ise_q']:.3g}; "
      "each cell: value in use (relative error)\n")
print("| parameter | nominal | " + " | ".join(n for n, _ in at) + " | true | within 5 % from |")
print("|---" * (len(at) + 4) + "|")
for k, name in enumerate(met["names"]):
    cells = [f"{p[i, k]:.4g} ({abs(p[i, k] - truth[k]) / abs(truth[k]):.2%})" for _, i in at]
    conv = met["converged_at"][k]
    print(f"| {name} | {p[0, k]:.4g} | " + " | ".join(cells)
          + f" | {truth[k]:.4g} | {'never' if conv is None else f'{conv:.2f} s'} |")
