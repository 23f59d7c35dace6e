"""telerecon benchmark: every figure a ratio against a baseline run in this process.

    python benchmarks/bench.py [--repeat 3] [--quick]

B1  pipeline: the 100 s ``ideal`` scenario (plant, SMDO, three observers,
    metrics; no logging) against a bare loop that only steps the same MuJoCo
    model with the same zero-order-hold PD torque.               goal <= 1.2
B2  observers only: the three local observers over a recorded 100 000-sample
    trajectory, as a fraction of B1's bare MuJoCo time.          goal <= 5 %
B3  delay sweep: 30 delays x 3 methods on one plant trajectory, against one
    single-delay run.                                            goal <= 3x
B4  growth: B1 at T = 25, 50, 100, 200 s and d = 0.5, 1, 2, 4 s; cost must
    grow linearly in T and stay flat in d (slopes printed).
B5  our observers against a straightforward per-step numpy implementation of
    the same equations (the baseline a user would write).
C   numba: compile time from a cold cache and load time from a warm one, in
    fresh processes (reported apart from the figures above).

Each timing is the best of ``--repeat`` runs after a warm-up.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import mujoco
import numpy as np

from telerecon.config import Config, apply_overrides, load_scenario
from telerecon.engine import Case, _step_observers, run_cases, simulate_remote
from telerecon.local import Observer
from telerecon.local.registry import PAPER
from telerecon.remote import PaperReference, Plant, sent_reference
from telerecon.robot import compile_model, load_spec
from telerecon.robot.nominal import build_nominal


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


# ---------------------------------------------------------------- baselines


def bare_mujoco(cfg: Config) -> None:
    """Step the plant's model with the same ZOH PD torque: the least a simulation must do."""
    m = compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt)
    d = mujoco.MjData(m)
    d.qpos[:] = cfg.sim.q0
    n = cfg.steps
    t = np.arange(n) * cfg.sim.dt
    q_ref, qd_ref = sent_reference(cfg)(t)
    kp, kd = np.asarray(cfg.controller.kp), np.asarray(cfg.controller.kd)
    qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
    for i in range(n):
        ctrl[:] = kp * (q_ref[i] - qpos) + kd * (qd_ref[i] - qvel)
        mujoco.mj_step(m, d)


def numpy_observer(rx: dict, model, D: int, dt: float, Kp: float, alpha: float, k: float,
                   q0, qd0) -> np.ndarray:
    """The proposed observer written the way a user would: per-step numpy, ring buffers, RK4."""
    n = len(rx["valid"])
    x1, x2 = np.array(q0, float), np.array(qd0, float)
    h1, h2, hg = np.tile(x1, (D, 1)), np.tile(x2, (D, 1)), np.zeros((D, 2))
    S = np.zeros(2)
    out = np.empty((n, 2))
    zero = np.zeros(2)
    for i in range(n):
        out[i] = x1
        r = i % D
        if rx["valid"][i]:
            rd = (rx["qd"][i] - h2[r]) + alpha * (rx["q"][i] - h1[r]) - S
            a2 = k * rx["eta_hat"][i] + Kp * rd
        else:
            a2 = zero
        g = a2
        S = S + dt * g - dt * hg[r]
        hg[r], h1[r], h2[r] = g, x1, x2

        def f(y1, y2, a2=a2):
            return y2, model.accel(y1, y2) + a2

        k1 = f(x1, x2)
        k2 = f(x1 + dt / 2 * k1[0], x2 + dt / 2 * k1[1])
        k3 = f(x1 + dt / 2 * k2[0], x2 + dt / 2 * k2[1])
        k4 = f(x1 + dt * k3[0], x2 + dt * k3[1])
        x1 = x1 + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 = x2 + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return out


# ---------------------------------------------------------------- figures


def pipeline(cfg: Config) -> None:
    run_cases([Case("", {}, cfg)])


def received(cfg: Config, remote) -> dict:
    D = cfg.delay_steps
    out = {}
    for key, v in (("q", remote.q), ("qd", remote.qd), ("eta_hat", remote.eta_hat),
                   ("tau_hat", remote.tau_hat)):
        s = np.zeros_like(v)
        s[D:] = v[: len(v) - D]
        out[key] = s
    out["valid"] = np.arange(len(v)) >= D
    return out


def observers_only(cfg: Config, rx: dict, model) -> None:
    """The three observers over received samples, as the runner steps them (all cores)."""
    s, loc = cfg.sim, cfg.local
    jobs = [(0, m, Observer(m, model, cfg.delay_steps, s.dt, s.q0, s.qd0, loc.Kp, loc.alpha,
                            cfg.smdo.k, loc.hgp_theta)) for m in ("proposed", "no_torque", "hgp")]
    _step_observers(jobs, {0: rx}, len(rx["valid"]))


def observers_serial(cfg: Config, rx: dict, model) -> None:
    s, loc = cfg.sim, cfg.local
    for m in ("proposed", "no_torque", "hgp"):
        Observer(m, model, cfg.delay_steps, s.dt, s.q0, s.qd0, loc.Kp, loc.alpha, cfg.smdo.k,
                 loc.hgp_theta).step(rx)


def slope(x, y) -> tuple[float, float]:
    """Least-squares slope and the intercept's share of the largest value."""
    a, b = np.polyfit(x, y, 1)
    return float(a), float(b / max(y))


def numba_cold_and_warm() -> tuple[float, float]:
    code = ("import time; t=time.perf_counter(); "
            "from telerecon.config import load_scenario; "
            "from telerecon.engine import run_scenario; "
            "run_scenario(load_scenario('compare', {'sim.T': 0.01, 'channel.delay': 0.0})); "
            "print(time.perf_counter()-t)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = [sys.executable, "-c", code]
        cold = float(subprocess.run(run, env=env, capture_output=True, text=True,
                                    check=True).stdout)
        warm = float(subprocess.run(run, env=env, capture_output=True, text=True,
                                    check=True).stdout)
    return cold, warm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="B4 at fewer points, no B5 at 100 s")
    args = ap.parse_args()
    R = args.repeat
    # the paper's three observers: the figures below are defined on them
    ideal = load_scenario("ideal", {"local.methods": list(PAPER)}).config

    pipeline(apply_overrides(ideal, {"sim.T": 5.0}))  # warm-up: numba cache, MuJoCo compile
    rows = []

    t_bare = best(lambda: bare_mujoco(ideal), R)
    t_pipe = best(lambda: pipeline(ideal), R)
    t_plant = best(lambda: Plant(ideal.robot.mjcf, ideal.sim.dt, ideal.sim.gravity,
                                 ideal.sim.q0, ideal.sim.qd0, 30.0, 10.0, PaperReference(), 0.0,
                                 np.random.default_rng(0)).step(ideal.steps), R)
    rows.append(("B1", "pipeline / bare MuJoCo loop (ideal, 100 s)", t_pipe / t_bare, "<= 1.2",
                 t_pipe / t_bare <= 1.2, f"{t_pipe:.3f} s / {t_bare:.3f} s; "
                 f"/ our compiled plant loop alone ({t_plant:.3f} s): {t_pipe / t_plant:.2f}"))

    remote = simulate_remote(ideal)
    rx = received(ideal, remote)
    model = build_nominal(ideal)
    t_obs = best(lambda: observers_only(ideal, rx, model), R)
    t_ser = best(lambda: observers_serial(ideal, rx, model), R)
    rows.append(("B2", "3 observers, 100 000 samples / bare MuJoCo", t_obs / t_bare, "<= 0.05",
                 t_obs / t_bare <= 0.05, f"{t_obs * 1e3:.1f} ms on {os.cpu_count()} cores; "
                 f"one core {t_ser * 1e3:.1f} ms = {t_ser / t_bare:.3f}"))

    delays = [round(0.1 * i, 1) for i in range(1, 31)]
    sweep = [Case(f"d={d}", {}, apply_overrides(ideal, {"channel.delay": d})) for d in delays]
    t_sweep = best(lambda: run_cases(sweep), R)
    rows.append(("B3", "30 delays x 3 methods / one run", t_sweep / t_pipe, "<= 3",
                 t_sweep / t_pipe <= 3, f"{t_sweep:.3f} s"))

    # B4 on the gravity-free arm, where every observer runs every step: with
    # gravity some diverge and freeze, which changes the work for reasons
    # that have nothing to do with d or T.
    flat_cfg = apply_overrides(ideal, {"sim.gravity": 0.0})
    Ts = [25.0, 50.0, 100.0] if args.quick else [25.0, 50.0, 100.0, 200.0]
    ds = [0.5, 1.0, 2.0, 4.0]
    tT = [best(lambda T=T: pipeline(apply_overrides(flat_cfg, {"sim.T": T})), R) for T in Ts]
    td = [best(lambda d=d: pipeline(apply_overrides(flat_cfg, {"channel.delay": d})), R)
          for d in ds]
    sT, iT = slope(Ts, tT)
    sd, _ = slope(ds, td)
    flat = (max(td) - min(td)) / np.mean(td)
    rows.append(("B4", "cost vs T: slope (s per sim s)", sT, "linear", abs(iT) < 0.1,
                 "  ".join(f"T={T:g}:{t:.2f}s" for T, t in zip(Ts, tT, strict=True))
                 + f"  intercept {iT:+.1%} of max"))
    rows.append(("B4", "cost vs d: slope (s per s of delay)", sd, "flat", flat < 0.1,
                 "  ".join(f"d={d:g}:{t:.2f}s" for d, t in zip(ds, td, strict=True))
                 + f"  spread {flat:.1%}"))

    # B5 on the gravity-free arm, where the observer converges: in the diverging
    # gravity case rounding differences grow without bound and say nothing.
    g0 = apply_overrides(ideal, {"sim.gravity": 0.0})
    rx = received(g0, simulate_remote(g0))
    model = build_nominal(g0)
    n5 = 20_000 if args.quick else 100_000
    rx5 = {k: v[:n5] for k, v in rx.items()}
    D = ideal.delay_steps
    s, loc = ideal.sim, ideal.local

    def ours():
        Observer("proposed", model, D, s.dt, s.q0, s.qd0, loc.Kp, loc.alpha,
                 ideal.smdo.k).step(rx5)

    t_np = best(lambda: numpy_observer(rx5, model, D, s.dt, loc.Kp, loc.alpha, ideal.smdo.k,
                                       s.q0, s.qd0), 1)
    t_ours = best(ours, R)
    ref = numpy_observer(rx5, model, D, s.dt, loc.Kp, loc.alpha, ideal.smdo.k, s.q0, s.qd0)
    agree = np.abs(Observer("proposed", model, D, s.dt, s.q0, s.qd0, loc.Kp, loc.alpha,
                            ideal.smdo.k).step(rx5).x1 - ref).max()
    rows.append(("B5", f"speed-up over per-step numpy ({n5} samples)", t_np / t_ours, "-", True,
                 f"{t_np:.2f} s vs {t_ours * 1e3:.1f} ms, max |diff| {agree:.1e} rad"))

    # B6: cost per step against the number of joints, every arm on MuJoCo-computed dynamics
    b6 = []
    for name, over in (("compare", {"nominal.backend": "mujoco"}), ("arm3_ideal", {}),
                       ("arm7_hard", {})):
        c = load_scenario(name, {**over, "sim.T": 20.0, "channel.delay": 1.0,
                                 "local.methods": ["proposed", "no_torque", "hgp"],
                                 "disturbance.amplitude": 0.0}).config
        pipeline(apply_overrides(c, {"sim.T": 2.0}))  # warm-up
        tb = best(lambda c=c: bare_mujoco(c), R) / c.steps
        tp = best(lambda c=c: pipeline(c), R) / c.steps
        b6.append((len(c.sim.q0), tb, tp))
    base_b, base_p = b6[0][1], b6[0][2]
    for n, tb, tp in b6:
        rows.append(("B6", f"n = {n}: pipeline / bare MuJoCo per step", tp / tb, "-", True,
                     f"{tp * 1e6:.2f} us vs {tb * 1e6:.2f} us; growth from n = 2: pipeline "
                     f"x{tp / base_p:.2f}, MuJoCo x{tb / base_b:.2f}"))

    cold, warm = numba_cold_and_warm()

    print(f"telerecon benchmark (best of {R}; mujoco {mujoco.__version__}, numpy "
          f"{np.__version__})")
    print(f"{'':3} {'figure':<46} {'value':>9}  {'goal':<8} {'':4} detail")
    for key, what, val, goal, ok, detail in rows:
        print(f"{key:3} {what:<46} {val:9.4g}  {goal:<8} {'OK' if ok else 'MISS':4} {detail}")
    print(f"C   numba compile from a cold cache {cold:.2f} s; start-up with a warm cache "
          f"{warm:.2f} s (both include imports)")


if __name__ == "__main__":
    main()
