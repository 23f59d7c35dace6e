"""``adaptive`` beside ``twin`` and ``extrapolate`` on every link model the channel offers:
ISE q (rad^2 s) per link, on ``hard`` (its T, 100 s, unless ``--T``) and ``arm7_hard``
(``--arm7-T``, 30 s by default), and whether adaptive is at most the twin on each.

``.venv/bin/python scripts/adaptive_links.py`` (under a minute on two cores);
``--only hard`` or ``--only arm7_hard`` for one preset.  Markdown on stdout.  The
first two rows of ``hard`` are the issue's goal 1: adaptive on a 100 Hz link whose
jitter reorders about half the packets, against its clean-link ISE.
"""

from __future__ import annotations

import argparse
import time

from telerecon.api import run
from telerecon.config import load_scenario

#: (name, overrides): every link model of the channel, one fault (or two) at a time
LINKS: tuple[tuple[str, dict], ...] = (
    ("clean", {}),
    ("rate=100 jitter=0.05", {"channel.rate": 100, "channel.jitter": 0.05}),
    ("loss=0.05 loss_burst=3", {"channel.loss": 0.05, "channel.loss_burst": 3}),
    ("jitter=0.03", {"channel.jitter": 0.03}),
    ("rate=100 jitter=0.03", {"channel.rate": 100, "channel.jitter": 0.03}),
    ("delay_amplitude=0.3 delay_frequency=1", {"channel.delay_amplitude": 0.3,
                                               "channel.delay_frequency": 1.0}),
    ("duplicate=0.1", {"channel.duplicate": 0.1}),
    ("rate=50", {"channel.rate": 50}),
    ("forward.jitter=0.01 forward.loss=0.1", {"channel.forward.jitter": 0.01,
                                              "channel.forward.loss": 0.1}),
)
METHODS = ["adaptive", "twin", "extrapolate"]


def _fmt(m: dict) -> str:
    """A method's ISE, or when it diverged."""
    return f"{m['ise_q']:.4g}" if m["ise_q"] is not None else f"diverged at {m['diverged_at']} s"


def table(preset: str, T: float | None) -> None:
    over = {"local.methods": METHODS, **({} if T is None else {"sim.T": T})}
    cfgs = {name: load_scenario(preset, {**over, **link}).config for name, link in LINKS}
    t0 = time.perf_counter()
    res = {r.label: r.metrics for r in run(cfgs, keep=False)}
    T_run = next(iter(cfgs.values())).sim.T
    print(f"\n### `{preset}`, T = {T_run:g} s ({time.perf_counter() - t0:.0f} s)\n")
    print("| link | adaptive | twin | extrapolate | adaptive / twin | adaptive <= twin |")
    print("|---|---|---|---|---|---|")
    for name, _ in LINKS:
        m = res[name]
        ise = {k: m[k]["ise_q"] for k in METHODS}
        a, t = ise["adaptive"], ise["twin"]
        ok = "yes" if a is not None and t is not None and a <= t else "**no**"
        ratio = f"{a / t:.3g}" if a is not None and t is not None else "-"
        print(f"| {name} | {_fmt(m['adaptive'])} | {_fmt(m['twin'])} | "
              f"{_fmt(m['extrapolate'])} | {ratio} | {ok} |")
    if preset == "hard":
        clean, jit = res["clean"]["adaptive"]["ise_q"], res[LINKS[1][0]]["adaptive"]["ise_q"]
        print(f"\nadaptive, {LINKS[1][0]} against clean: {jit / clean:.3f} x (goal <= 1.2)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, default=None, help="hard's horizon (default its own)")
    ap.add_argument("--arm7-T", type=float, default=30.0, help="arm7_hard's horizon")
    ap.add_argument("--only", choices=["hard", "arm7_hard"], default=None)
    a = ap.parse_args()
    if a.only in (None, "hard"):
        table("hard", a.T)
    if a.only in (None, "arm7_hard"):
        table("arm7_hard", a.arm7_T)


if __name__ == "__main__":
    main()
