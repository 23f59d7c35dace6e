"""Every number docs/BEYOND.md gives for ``adaptive``: ISE q (rad^2 s) on ``hard`` and
``arm7_hard`` beside the twin, the twin on the exact model (the floor), and the naive
baselines, split over [0, d], [d, 2d] and [2d, T]; wrong beliefs about the PD gains; ten
seeds; uneven mass errors on arm7; and when adaptive's error rate reaches the floor's.

``python scripts/adaptive_results.py`` (about two minutes).  Markdown on stdout.
"""

import numpy as np

from telerecon.config import load_scenario
from telerecon.engine import observe, simulate_remote

EXACT = {"hard": {"nominal.m_a": 1.0, "nominal.m_b": 0.5, "nominal.l_a": 0.5,
                  "nominal.l_b": 0.5},
         "arm7_hard": {"nominal.mass_scale": 1.0, "nominal.body_mass_scale": {}}}
_remote: dict[str, object] = {}


def errors(preset: str, over: dict, methods: list[str]) -> tuple[object, dict]:
    """Per method, the squared error of each step times dt."""
    cfg = load_scenario(preset, {**over, "local.methods": methods}).config
    key = repr(sorted((k, repr(v)) for k, v in over.items()
                      if not k.startswith(("local.", "channel."))))  # the SMDO uses nominal
    if (preset, key) not in _remote:
        _remote[preset, key] = simulate_remote(cfg)
    r = _remote[preset, key]
    out = observe(cfg, r)
    return cfg, {m: ((r.q - out.x1[m]) ** 2).sum(1) * cfg.sim.dt for m in out.x1}


def split(cfg, e2) -> str:
    D = cfg.delay_steps
    return (f"{e2.sum():.3g} | {e2[:D].sum():.2g} | {e2[D:2 * D].sum():.2g} | "
            f"{e2[2 * D:].sum():.2g}")


def reaches(cfg, e2, floor) -> str:
    """When the ISE over [t, t + 1 s] first falls to twice the floor's mean rate (t >= d)."""
    D, dt = cfg.delay_steps, cfg.sim.dt
    rate = floor[2 * D:].sum() / ((len(floor) - 2 * D) * dt)
    w = np.convolve(e2, np.ones(round(1 / dt)), "valid")
    k = np.flatnonzero(w <= 2 * rate)
    k = k[k >= D]
    return "never" if not len(k) else f"{k[0] * dt - cfg.channel.delay:.2f} s after d"


def table(preset: str, base: dict, delays: list[float]) -> None:
    print(f"\n### `{preset}`{' with ' + str(base) if base else ''}\n")
    print("| method | d | ISE [0, T] | [0, d] | [d, 2d] | [2d, T] | 2x floor rate reached |")
    print("|---|---|---|---|---|---|---|")
    for d in delays:
        over = {**base, "channel.delay": d}
        cfg, e = errors(preset, over, ["adaptive", "twin", "hold", "extrapolate"])
        _, off = errors(preset, {**over, "local.adaptive_reanchor": False}, ["adaptive"])
        _, ex = errors(preset, {**over, **EXACT[preset]}, ["twin", "adaptive"])
        rows = [("adaptive", e["adaptive"]), ("adaptive, no re-anchoring", off["adaptive"]),
                ("twin", e["twin"]), ("twin, exact model (floor)", ex["twin"]),
                ("adaptive, exact model", ex["adaptive"]), ("hold", e["hold"]),
                ("extrapolate", e["extrapolate"])]
        if preset != "hard":
            _, full = errors(preset, {**over, "local.adaptive_parameters": "inertial"},
                             ["adaptive"])
            rows.insert(2, ("adaptive, 10 parameters per body", full["adaptive"]))
        for name, v in rows:
            when = reaches(cfg, v, ex["twin"]) if name.startswith("adaptive") else ""
            print(f"| {name} | {d:g} s | {split(cfg, v)} | {when} |")


def main() -> None:
    table("hard", {}, [2.0, 4.0])
    print("\n### `hard`, d = 2 s: the PD gains believed wrong\n")
    print("| belief | adaptive: ISE [0, T] | [0, d] | [d, 2d] | [2d, T] | twin |")
    print("|---|---|---|---|---|---|")
    kp, kd = np.array([30.0, 30.0]), np.array([10.0, 10.0])
    for name, over in (("k_p, k_d at 0.7", {"local.assumed_kp": list(0.7 * kp),
                                             "local.assumed_kd": list(0.7 * kd)}),
                       ("k_p, k_d at 1.3", {"local.assumed_kp": list(1.3 * kp),
                                             "local.assumed_kd": list(1.3 * kd)}),
                       ("k_p at 0.7", {"local.assumed_kp": list(0.7 * kp)}),
                       ("k_p at 1.3", {"local.assumed_kp": list(1.3 * kp)})):
        cfg, e = errors("hard", over, ["adaptive", "twin"])
        assert np.all(np.asarray(cfg.controller.kp) == kp)
        assert np.all(np.asarray(cfg.controller.kd) == kd)
        print(f"| {name} | {split(cfg, e['adaptive'])} | {e['twin'].sum():.3g} |")
    print("\n### `hard`, d = 2 s, seeds 0-9\n")
    ise = {"adaptive": [], "twin": []}
    for seed in range(10):
        _, e = errors("hard", {"sim.seed": seed}, ["adaptive", "twin"])
        for m in ise:
            ise[m].append(e[m].sum())
    for m, v in ise.items():
        print(f"* {m}: worst {max(v):.3g}, median {np.median(v):.3g}, best {min(v):.3g}")
    table("arm7_hard", {}, [2.0])
    table("arm7_hard", {"nominal.mass_scale": 1.0,
                        "nominal.body_mass_scale": {"upper_arm": 0.6, "forearm": 1.4}}, [2.0])
    table("arm7_hard", {"nominal.body_mass_scale": {"upper_arm": 0.6, "forearm": 1.4}}, [2.0])


if __name__ == "__main__":
    main()
