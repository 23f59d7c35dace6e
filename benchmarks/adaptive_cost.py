"""Wall time of one ``adaptive`` observer against one ``twin``: over ``hard`` (100 s, the
analytic two-link arm) and ``arm7_hard`` (60 s, seven joints through MuJoCo), on the
constant link and on a 100 Hz link whose jitter reorders about half the packets; and
over ``hard_real`` and ``arm7_real`` as their presets have them (identifying friction,
and on arm7_real the payload).

Both consume the same received stream in the same process; the best of five
runs each, after one run each that loads the compiled kernels.
``python benchmarks/adaptive_cost.py [EVERY]`` (EVERY sets ``local.adaptive_every``).
"""

import sys
import time

from telerecon.config import load_scenario
from telerecon.engine import simulate_remote
from telerecon.local.pipeline import LocalPipeline

extra = {"local.adaptive_every": int(sys.argv[1])} if len(sys.argv) > 1 else {}
JITTERY = {"channel.rate": 100, "channel.jitter": 0.05}
# hard_real and arm7_real with their presets' link and adaptive_parameters = "friction"
# (on arm7_real: the payload's ten parameters, the armatures and each joint's friction)
for preset, d, link in (("hard", 2.0, {}), ("hard", 4.0, {}), ("arm7_hard", 2.0, {}),
                        ("hard", 2.0, JITTERY), ("arm7_hard", 2.0, JITTERY),
                        ("hard_real", 2.0, None), ("arm7_real", 2.0, None)):
    cfg = load_scenario(preset, {"local.methods": ["twin", "adaptive"], "channel.delay": d,
                                 **(link or {}), **extra}).config
    rx = LocalPipeline(cfg).receive(simulate_remote(cfg))
    for o in LocalPipeline(cfg).observers.values():  # load the compiled kernels first
        o.step(rx)
    best: dict[str, float] = {}
    for _ in range(5):
        for m, o in LocalPipeline(cfg).observers.items():  # fresh observers
            t0 = time.perf_counter()
            o.step(rx)
            best[m] = min(best.get(m, 1e9), time.perf_counter() - t0)
    where = ("the preset's link, friction" if link is None else
             "constant link" if not link else "100 Hz, jitter 0.05 s")
    print(f"{preset}, d = {d:g} s, {where}: twin {best['twin']:.3f} s, "
          f"adaptive {best['adaptive']:.3f} s, ratio {best['adaptive'] / best['twin']:.2f}")
