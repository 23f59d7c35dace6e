"""Whole-process cost of the command line, as a user feels it, against plain MuJoCo loops.

    python benchmarks/startup.py [--repeat 5]

Every figure is a fresh process timed from spawn to exit, best of ``--repeat``
rounds; the rounds interleave the commands and their baselines, so a load
spike on this shared machine hits both sides of a ratio alike.

S1  ``telerecon run ideal --headless --json`` with the paper's three methods
    (the goal is defined on them), against a plain Python process that steps
    the same MJCF with the same PD law for the same 100 000 steps.  goal <= 1.2
S1b the same, as the preset runs (six methods: the three and three baselines).
S2  ``telerecon list`` (and ``--help``): seconds.                      goal <= 0.3 s
S3  ``telerecon run arm7_hard --headless --set sim.T=30`` with the three
    methods, against a plain Python loop on assets/arm7.xml.           goal <= 1.5
S4  per step at n = 7, in this process: the pipeline of S3 (plant, SMDO,
    three observers, metrics) against MuJoCo's step as bench.py's B6 takes it
    (a Python loop of mj_step under the PD law: the issue's "now 2.6"). goal <= 2.0
S4b the same against MuJoCo's step alone (``mj_step`` with ``nstep``, no Python
    in the loop): the stricter reading.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from telerecon.assets import asset_path
from telerecon.config import load_scenario

THREE = "local.methods=proposed,no_torque,hgp"

#: a plain Python loop, the least a user would write: MuJoCo's bindings, numpy, a PD law
PLAIN = r"""
import json, sys
import mujoco
import numpy as np
a = json.loads(sys.argv[1])
m = mujoco.MjModel.from_xml_path(a["mjcf"])
m.opt.gravity[:] = (0.0, 0.0, -a["g"])
m.opt.timestep = a["dt"]
d = mujoco.MjData(m)
d.qpos[:] = a["q0"]
d.qvel[:] = a["qd0"]
ref = np.load(a["ref"])
q_ref, qd_ref = ref["q"], ref["qd"]
kp, kd = np.asarray(a["kp"], float), np.asarray(a["kd"], float)
qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
for i in range(a["steps"]):
    ctrl[:] = kp * (q_ref[i] - qpos) + kd * (qd_ref[i] - qvel)
    mujoco.mj_step(m, d)
"""


def telerecon_cmd() -> list[str]:
    """The installed console script (what a user types), else ``python -m telerecon``."""
    script = Path(sys.executable).with_name("telerecon")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "telerecon"]


def plain_cmd(preset: str, sets: dict, folder: Path) -> list[str]:
    """The plain loop's command for ``preset``: same MJCF, gravity, dt, state, PD, steps."""
    from telerecon.remote.pipeline import sent_reference

    cfg = load_scenario(preset, sets).config
    t = np.arange(cfg.steps) * cfg.sim.dt
    q_ref, qd_ref = sent_reference(cfg)(t)
    ref = folder / f"{preset}_ref.npz"
    np.savez(ref, q=q_ref, qd=qd_ref)
    args = {"mjcf": str(asset_path(cfg.robot.mjcf)), "g": cfg.sim.gravity, "dt": cfg.sim.dt,
            "q0": list(cfg.sim.q0), "qd0": list(cfg.sim.qd0), "kp": cfg.controller.kp,
            "kd": cfg.controller.kd, "steps": cfg.steps, "ref": str(ref)}
    return [sys.executable, "-c", PLAIN, json.dumps(args)]


def stale_bytecode() -> list[str]:
    """The package's modules with no up-to-date .pyc, which every process compiles again.

    A machine may set PYTHONDONTWRITEBYTECODE (this one does): then nothing
    writes them but ``make bytecode``, and the figures would include compiling.
    """
    import importlib.util
    import tomllib

    root = Path(__file__).resolve().parents[1]
    dirs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    stale = []
    for folder in sorted(set(dirs["package-dir"].values())):
        for src in (root / folder).glob("*.py"):
            pyc = Path(importlib.util.cache_from_source(str(src)))
            head = pyc.read_bytes()[:16] if pyc.is_file() else b""
            st = src.stat()
            fresh = (len(head) == 16 and int.from_bytes(head[4:8], "little") == 0
                     and int.from_bytes(head[8:12], "little") == int(st.st_mtime) & 0xFFFFFFFF
                     and int.from_bytes(head[12:16], "little") == st.st_size & 0xFFFFFFFF)
            if not fresh:
                stale.append(str(src.relative_to(root)))
    return stale


def wall(cmd: list[str]) -> float:
    """Seconds from spawn to exit of ``cmd`` (which must succeed)."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t0


def per_step_n7(repeat: int) -> tuple[float, float, float]:
    """Seconds per step on arm7_hard, T = 30 s, 3 methods: pipeline, Python loop, mj_step."""
    import mujoco
    from bench import bare_mujoco

    from telerecon.engine import Case, run_cases
    from telerecon.robot import compile_model, load_spec

    cfg = load_scenario("arm7_hard", {"sim.T": 30.0,
                                      "local.methods": ["proposed", "no_torque", "hgp"]}).config
    run_cases([Case("", {}, cfg)], keep=False)  # warm: numba cache, page cache
    best_p = best_b = best_m = float("inf")
    m = compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt)
    for _ in range(repeat):
        t0 = time.perf_counter()
        run_cases([Case("", {}, cfg)], keep=False)
        best_p = min(best_p, time.perf_counter() - t0)
        t0 = time.perf_counter()
        bare_mujoco(cfg)
        best_b = min(best_b, time.perf_counter() - t0)
        d = mujoco.MjData(m)
        d.qpos[:] = cfg.sim.q0
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=cfg.steps)
        best_m = min(best_m, time.perf_counter() - t0)
    return best_p / cfg.steps, best_b / cfg.steps, best_m / cfg.steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    tr = telerecon_cmd()
    stale = stale_bytecode()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cmds = {
            "plain_ideal": plain_cmd("ideal", {}, folder),
            "ideal3": [*tr, "run", "ideal", "--headless", "--json", "--set", THREE],
            "ideal6": [*tr, "run", "ideal", "--headless", "--json"],
            "list": [*tr, "list"],
            "help": [*tr, "--help"],
            "plain_arm7": plain_cmd("arm7_hard", {"sim.T": 30.0}, folder),
            "arm7": [*tr, "run", "arm7_hard", "--headless", "--set", "sim.T=30", "--set", THREE],
        }
        for cmd in cmds.values():  # warm-up: numba cache, page cache
            wall(cmd)
        load = [os.getloadavg()[0]]
        times: dict[str, list[float]] = {k: [] for k in cmds}
        for _ in range(args.repeat):
            for key, cmd in cmds.items():
                times[key].append(wall(cmd))
            load.append(os.getloadavg()[0])
    b = {k: min(v) for k, v in times.items()}
    p_step, b_step, m_step = per_step_n7(args.repeat)

    def row(key, what, val, goal, ok, detail):
        print(f"{key:3} {what:<50} {val:8.3f}  {goal:<8} {'OK' if ok else 'MISS':4} {detail}")

    print(f"telerecon start-up benchmark: whole processes, best of {args.repeat} "
          f"(load average during the rounds {min(load):.2f}-{max(load):.2f} on "
          f"{os.cpu_count()} cores)")
    if stale:
        print(f"note: {len(stale)} of the package's modules have no up-to-date .pyc "
              f"(e.g. {stale[0]}): every process compiled them; `make bytecode` writes them")
    r1 = b["ideal3"] / b["plain_ideal"]
    row("S1", "run ideal --headless --json (3 methods) / plain", r1, "<= 1.2", r1 <= 1.2,
        f"{b['ideal3']:.2f} s / {b['plain_ideal']:.2f} s")
    r1b = b["ideal6"] / b["plain_ideal"]
    row("S1b", "run ideal --headless --json (preset: 6) / plain", r1b, "-", True,
        f"{b['ideal6']:.2f} s / {b['plain_ideal']:.2f} s")
    row("S2", "telerecon list (s)", b["list"], "<= 0.3", b["list"] <= 0.3,
        f"--help {b['help']:.2f} s")
    r3 = b["arm7"] / b["plain_arm7"]
    row("S3", "run arm7_hard T=30 (3 methods) / plain", r3, "<= 1.5", r3 <= 1.5,
        f"{b['arm7']:.2f} s / {b['plain_arm7']:.2f} s")
    r4 = p_step / b_step
    row("S4", "per step n = 7: pipeline / Python mj_step loop", r4, "<= 2.0", r4 <= 2.0,
        f"{p_step * 1e6:.1f} us / {b_step * 1e6:.1f} us")
    row("S4b", "per step n = 7: pipeline / mj_step alone", p_step / m_step, "-", True,
        f"{p_step * 1e6:.1f} us / {m_step * 1e6:.1f} us")


if __name__ == "__main__":
    main()
