"""The robustness matrix: every method on every link x every model error x both arms, over seeds.

    .venv/bin/python scripts/robustness.py [--out docs] [--seeds 3] [--workers 2]
    make robustness

Links: ``clean`` (a constant d = 2 s), ``lossy`` (5 % of the packets lost, in bursts of
3), ``reorder100`` (100 packets/s whose 30 ms jitter reorders them) and ``varying``
(d(t) = 2 + 0.3 sin t).  Model errors, each alone and then all together; what the
local side does not know:

* ``mass``: the nominal model's masses (and inertias) x 0.8;
* ``payload``: a payload of a tenth of the arm's mass on its last link (two-link: 0.15 kg
  at the tip, on the point mass; arm7: arm7_real.xml's payload, 0.35 kg off the flange);
* ``friction``: viscous damping and Coulomb friction on every joint (arm7: and a larger
  armature), from two_link_real.xml and arm7_real.xml;
* ``sensor``: a 17-bit encoder (the angle truncated to 2 pi / 2^17), 1e-5 rad of angle
  noise, the velocity from the angle's differences through a 100 Hz low-pass, as a
  drive makes it;
* ``all``: the four together.

The two-link arm is ``hard`` with the exact nominal model (its own model error is the
``mass`` class here) at T = 40 s, its ``adaptive`` identifying friction besides the base
parameters (``local.adaptive_parameters = "friction"``, what one picks for a real arm: the
base parameters alone cannot take friction, and their estimate, biased by it, drove the twin
off in the friction cells, 4-300 x twin); arm7 is ``arm7_hard`` with the exact nominal
masses and the stiffer gains arm7_real needs to track its payload, at T = 30 s. The robot
files of the error classes are made from the shipped ones with MjSpec into a temporary
folder. Each (arm, error, seed) simulates its plant once for its four links.

Writes ``robustness.csv`` (one row per arm, error, link, seed and method),
``robustness.md`` (per cell: each method's mean ISE over the seeds, the best method, the
best naive baseline and whether it beats every observer, and adaptive against twin) and
``robustness.png`` (the heat map of log10 mean ISE; a method that diverged in any seed
is marked x).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from telerecon.local.registry import BASELINES, BUILT_IN

LINKS = {
    "clean": {},
    "lossy": {"channel.loss": 0.05, "channel.loss_burst": 3.0},
    "reorder100": {"channel.rate": 100.0, "channel.jitter": 0.03},
    "varying": {"channel.delay_amplitude": 0.3, "channel.delay_frequency": 1.0},
}
ERRORS = ("mass", "payload", "friction", "sensor", "all")
RES17 = 2 * math.pi / 2**17
SENSOR = {"sensor.resolution": RES17, "sensor.q_noise": 1e-5, "sensor.velocity": "filtered",
          "sensor.velocity_cutoff": 100.0}
#: arm7_real's gains (they track its payload; docs/BEYOND.md)
ARM7_KP = [60.0, 120.0, 30.0, 60.0, 12.0, 24.0, 10.0]
ARM7_KD = [8.0, 13.0, 4.0, 6.5, 1.0, 1.8, 0.8]
METHODS = list(BUILT_IN)
ARMS = {
    "two_link": ("hard", {"sim.T": 40.0, "nominal.m_a": 1.0, "nominal.m_b": 0.5,
                          "nominal.l_a": 0.5, "nominal.l_b": 0.5,
                          "local.adaptive_parameters": "friction"}),
    "arm7": ("arm7_hard", {"sim.T": 30.0, "nominal.mass_scale": 1.0, "controller.kp": ARM7_KP,
                           "controller.kd": ARM7_KD}),
}


def _assets() -> Path:
    from importlib.resources import files

    return Path(str(files("telerecon.assets")))


def make_models(folder: Path) -> dict[tuple[str, str], str]:
    """The robot files of each (arm, error class), written into ``folder``."""
    import mujoco

    a = _assets()
    out = {}
    two = mujoco.MjSpec.from_file(str(a / "two_link_arm.xml"))
    two.body("link_b").mass = 0.65  # 0.15 kg at the tip: a tenth of the arm's 1.5 kg
    out["two_link", "payload"] = two.to_xml()
    two_all = mujoco.MjSpec.from_file(str(a / "two_link_real.xml"))
    two_all.body("link_b").mass = 0.65
    out["two_link", "all"] = two_all.to_xml()
    real = mujoco.MjSpec.from_file(str(a / "arm7_real.xml"))
    base = mujoco.MjSpec.from_file(str(a / "arm7.xml"))
    payload = mujoco.MjSpec.from_file(str(a / "arm7_real.xml"))
    for j in payload.joints:  # the payload alone: arm7's own joints back
        b = base.joint(j.name)
        j.damping, j.frictionloss, j.armature = b.damping, b.frictionloss, b.armature
    out["arm7", "payload"] = payload.to_xml()
    friction = mujoco.MjSpec.from_file(str(a / "arm7_real.xml"))
    friction.delete(friction.body("payload"))
    out["arm7", "friction"] = friction.to_xml()
    out["arm7", "all"] = real.to_xml()
    paths = {}
    for (arm, err), xml in out.items():
        p = folder / f"{arm}_{err}.xml"
        p.write_text(xml)
        paths[arm, err] = str(p)
    paths["two_link", "friction"] = "two_link_real.xml"
    return paths


def cell_overrides(arm: str, err: str, models: dict) -> dict:
    """What the error class ``err`` changes of the arm's base."""
    over: dict = {}
    if err in ("mass", "all"):
        over["nominal.mass_scale"] = 0.8
    if err in ("payload", "friction", "all"):
        over["robot.mjcf"] = models[arm, err]
        if arm == "arm7":
            over["nominal.mjcf"] = "arm7.xml"  # the vendor's model beside the real arm
        else:
            over["nominal.mjcf"] = "two_link_arm.xml"
    if err in ("sensor", "all"):
        over.update(SENSOR)
    return over


def run_cell(job: tuple) -> list[dict]:
    """One (arm, error, seed): its plant once, observed over every link."""
    import telerecon as tr
    from telerecon.config import apply_overrides, load_scenario

    arm, err, seed, models = job
    preset, base = ARMS[arm]
    cfg = load_scenario(preset, {**base, **cell_overrides(arm, err, models),
                                 "sim.seed": seed, "local.methods": METHODS}).config
    cases = {link: apply_overrides(cfg, over) for link, over in LINKS.items()}
    rows = []
    for r in tr.run(cases, keep=False):
        for m in METHODS:
            met = r.metrics[m]
            rows.append({"arm": arm, "error": err, "link": r.label, "seed": seed, "method": m,
                         "ise_q": met["ise_q"], "diverged": met["diverged"],
                         "diverged_at": met["diverged_at"], "failed": met.get("failed")})
    return rows


def _mean(rows: list[dict]) -> tuple[float, bool]:
    """Mean ISE over the seeds, and whether any seed diverged (then the mean is inf)."""
    bad = any(r["diverged"] or r["ise_q"] is None or not math.isfinite(r["ise_q"])
              for r in rows)
    return (math.inf if bad else float(np.mean([r["ise_q"] for r in rows]))), bad


def summarize(rows: list[dict]) -> tuple[list[tuple], dict]:
    cells = {}
    for r in rows:
        cells.setdefault((r["arm"], r["error"], r["link"]), {}).setdefault(
            r["method"], []).append(r)
    table = {}
    for key, by in cells.items():
        table[key] = {m: _mean(by[m]) for m in METHODS}
    order = [(a, e, li) for a in ARMS for e in ERRORS for li in LINKS if (a, e, li) in table]
    return order, table


def _fmt(v: float) -> str:
    return "div." if not math.isfinite(v) else f"{v:.2e}"


def write_markdown(path: Path, order, table, seeds: int) -> None:
    lines = [f"Mean ISE of q (rad² s) over {seeds} seeds per cell; `div.` = diverged in at "
             "least one seed (|e₁| > π). **Bold**: the cell's best method. `adaptive/twin` "
             "is the ratio of their mean ISE. `baseline wins` when the best of "
             f"{', '.join(BASELINES)} beats every observer.", "",
             "| arm | error | link | " + " | ".join(METHODS)
             + " | best | adaptive/twin | baseline wins |",
             "|" + "---|" * (len(METHODS) + 6)]
    for key in order:
        vals = {m: table[key][m][0] for m in METHODS}
        best = min(vals, key=vals.get)
        obs = min(v for m, v in vals.items() if m not in BASELINES)
        base = min(vals[b] for b in BASELINES)
        ratio = vals["adaptive"] / vals["twin"] if math.isfinite(vals["twin"]) else math.nan
        cells = [f"**{_fmt(v)}**" if m == best else _fmt(v) for m, v in vals.items()]
        lines.append(f"| {' | '.join(key)} | " + " | ".join(cells)
                     + f" | {best} | {ratio:.2f} | {'yes' if base < obs else 'no'} |")
    n = len(order)
    worse = [k for k in order if not table[k]["adaptive"][0] <= table[k]["twin"][0]]
    base_wins = [k for k in order
                 if min(table[k][b][0] for b in BASELINES)
                 < min(v[0] for m, v in table[k].items() if m not in BASELINES)]
    lines += ["", f"adaptive ≤ twin in {n - len(worse)} of {n} cells"
              + (f"; not in: {', '.join('/'.join(k) for k in worse)}" if worse else "") + ".",
              f"A naive baseline beats every observer in {len(base_wins)} of {n} cells"
              + (f": {', '.join('/'.join(k) for k in base_wins)}" if base_wins else "") + "."]
    path.write_text("\n".join(lines) + "\n")


def write_figure(path: Path, order, table) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    z = np.array([[table[k][m][0] for m in METHODS] for k in order])
    logz = np.log10(np.where(np.isfinite(z), z, np.nan))
    fig, ax = plt.subplots(figsize=(9, 0.28 * len(order) + 1.6))
    im = ax.imshow(logz, aspect="auto", cmap="viridis_r")
    for i, j in zip(*np.nonzero(~np.isfinite(z)), strict=True):
        ax.text(j, i, "x", ha="center", va="center", color="crimson", fontsize=9)
    ax.set_xticks(range(len(METHODS)), METHODS, rotation=40, ha="right")
    ax.set_yticks(range(len(order)), [" / ".join(k) for k in order], fontsize=7)
    fig.colorbar(im, ax=ax, label="log10 mean ISE q (rad² s); x = diverged")
    ax.set_title("Robustness matrix: arm / model error / link")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs", help="folder for robustness.{csv,md,png}")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.workers < 1:
        print("robustness: --seeds and --workers must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="telerecon-robustness-") as tmp:
        models = make_models(Path(tmp))
        jobs = [(a, e, s, models) for a in ARMS for e in ERRORS for s in range(args.seeds)]
        with ProcessPoolExecutor(args.workers) as pool:
            for i, part in enumerate(pool.map(run_cell, jobs), 1):
                rows += part
                print(f"robustness: {i}/{len(jobs)} {part[0]['arm']} {part[0]['error']} "
                      f"seed {part[0]['seed']}", file=sys.stderr, flush=True)
    with open(out / "robustness.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    order, table = summarize(rows)
    write_markdown(out / "robustness.md", order, table, args.seeds)
    write_figure(out / "robustness.png", order, table)
    print((out / "robustness.md").read_text().rsplit("\n\n", 1)[-1].strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
