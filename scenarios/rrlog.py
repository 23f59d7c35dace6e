"""Rerun logging of a run: bulk time series on the ``sim_time`` timeline.

Everything is sent with ``rr.send_columns`` (one call per entity and chunk),
never per-step ``rr.log``.  Entity layout (``<case>/`` prefixes each path when
a scenario has several cases)::

    remote/q            q per joint (rad), with remote/q_ref and the delayed sample
    remote/qd           q dot (rad/s)
    remote/q_ref        reference q_r (rad)
    remote/tau          input torque tau (N m)
    smdo/tau_hat        estimated torque (N m)
    smdo/eta_hat        etahat
    smdo/e2             eta - etahat, with eta = k^-1 M^-1(q) tau of the true plant
    channel/q_d         q(t - d) as received (rad)
    channel/qd_d        qd(t - d) as received (rad/s)
    channel/eta_d       etahat(t - d) as received
    local/<m>/x1        reconstructed angles (rad)
    local/<m>/x2        reconstructed velocities (rad/s)
    local/<m>/eps1      q - x1 (rad)
    local/<m>/eps2      qd - x2 (rad/s)

Each entity holds one series per joint (``a``, ``b``), named by a static
``SeriesLines``.
"""

from __future__ import annotations

import re

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from robot import MujocoModel, compile_model, load_spec
from scenarios.runner import CaseResult

JOINTS = ("a", "b")
METHOD_COLORS = {"proposed": (31, 119, 180), "no_torque": (214, 39, 40),
                 "hgp": (44, 160, 44)}
TRUE_COLORS = ((20, 20, 20), (110, 110, 110))


def case_path(label: str) -> str:
    """Entity-path prefix of a case ("" for a single-case run)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label)


def _joint_colors(base: tuple[int, int, int]) -> list[tuple[int, int, int]]:
    # joint b a lighter shade of the same hue, so a method keeps its colour
    light = tuple(int(c + (255 - c) * 0.45) for c in base)
    return [base, light]


def _series(rec: rr.RecordingStream, path: str, label: str, unit: str,
            colors: list[tuple[int, int, int]] | None = None) -> None:
    names = [f"{label} {j} ({unit})" for j in JOINTS]
    rec.log(path, rr.SeriesLines(names=names, colors=colors), static=True)


def sim_time(t: np.ndarray) -> rr.TimeColumn:
    """The ``sim_time`` index column for times ``t`` (s).

    Rounded to whole nanoseconds here: given float seconds, TimeColumn
    truncates, which puts about 1 % of the samples 1 ns early.
    """
    ns = np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)
    return rr.TimeColumn("sim_time", duration=ns.astype("timedelta64[ns]"))


def send_series(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray) -> None:
    """Send one (N, n) array of samples at times ``t`` (s) as one column chunk."""
    rr.send_columns(path, indexes=[sim_time(t)],
                    columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values)),
                    recording=rec)


def true_eta(res: CaseResult, sl: slice) -> np.ndarray:
    """eta = k^-1 M^-1(q) tau of the true plant at the samples ``sl`` (for e2)."""
    cfg = res.config
    plant = MujocoModel(compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt))
    M = plant.mass_matrix_batch(res.remote.q[sl])
    return np.linalg.solve(M, res.remote.tau[sl][..., None])[..., 0] / cfg.smdo.k


def log_case(rec: rr.RecordingStream, res: CaseResult, prefix: str = "") -> None:
    """Log one case's trajectories (decimated by ``log.every``) under ``prefix``."""
    every = res.config.log.every
    sl = slice(None, None, every)
    r, loc = res.remote, res.local
    t = r.t[sl]
    p = f"{prefix}/" if prefix else ""

    def put(path, values, label, unit, colors=None):
        _series(rec, p + path, label, unit, colors)
        send_series(rec, p + path, t, values[sl])

    put("remote/q", r.q, "q", "rad", list(TRUE_COLORS))
    put("remote/qd", r.qd, "qd", "rad/s", list(TRUE_COLORS))
    put("remote/q_ref", r.q_ref, "q_ref", "rad", [(150, 150, 150), (190, 190, 190)])
    put("remote/tau", r.tau, "tau", "N m", list(TRUE_COLORS))
    put("smdo/tau_hat", r.tau_hat, "tau_hat", "N m", _joint_colors((148, 103, 189)))
    put("smdo/eta_hat", r.eta_hat, "eta_hat", "rad/s^2", _joint_colors((148, 103, 189)))
    _series(rec, p + "smdo/e2", "e2", "rad/s^2", _joint_colors((140, 86, 75)))
    send_series(rec, p + "smdo/e2", t, true_eta(res, sl) - r.eta_hat[sl])
    # Before the first arrival nothing was received: leave those samples out
    # rather than draw zeros that were never sent.
    arrived = loc.valid[sl]
    if arrived.any():
        for path, values, label, unit in (("channel/q_d", loc.q_d, "q(t-d)", "rad"),
                                          ("channel/qd_d", loc.qd_d, "qd(t-d)", "rad/s"),
                                          ("channel/eta_d", loc.eta_d, "eta_hat(t-d)",
                                           "rad/s^2")):
            _series(rec, p + path, label, unit, _joint_colors((255, 127, 14)))
            send_series(rec, p + path, t[arrived], values[sl][arrived])
    for m in loc.x1:
        col = _joint_colors(METHOD_COLORS.get(m, (23, 190, 207)))
        put(f"local/{m}/x1", loc.x1[m], f"x1 {m}", "rad", col)
        put(f"local/{m}/x2", loc.x2[m], f"x2 {m}", "rad/s", col)
        put(f"local/{m}/eps1", r.q - loc.x1[m], f"eps1 {m}", "rad", col)
        put(f"local/{m}/eps2", r.qd - loc.x2[m], f"eps2 {m}", "rad/s", col)
    _log_events(rec, res, p)


def _log_events(rec: rr.RecordingStream, res: CaseResult, p: str) -> None:
    d = res.config.channel.delay
    rec.set_time("sim_time", duration=d)
    rec.log(p + "events", rr.TextLog(f"first sample received at t = {d:g} s", level="INFO"))
    for m, met in res.metrics.items():
        if isinstance(met, dict) and met.get("diverged"):
            rec.set_time("sim_time", duration=met["diverged_at"])
            rec.log(p + "events", rr.TextLog(
                f"{m} diverged at t = {met['diverged_at']:.3f} s", level="WARN"))
    rec.reset_time()


def blueprint(results: list[CaseResult]) -> rrb.Blueprint:
    """Time-series panels: angles, velocities, torques, angle and velocity errors."""
    tabs = []
    for res in results:
        p = f"/{case_path(res.label)}" if res.label else ""
        methods = list(res.local.x1)
        views = [
            rrb.TimeSeriesView(name="joint angles q, x1, q(t-d) (rad)", origin=p or "/",
                               contents=[f"{p}/remote/q", f"{p}/remote/q_ref",
                                         f"{p}/channel/q_d"]
                               + [f"{p}/local/{m}/x1" for m in methods]),
            rrb.TimeSeriesView(name="joint velocities qd, x2 (rad/s)", origin=p or "/",
                               contents=[f"{p}/remote/qd", f"{p}/channel/qd_d"]
                               + [f"{p}/local/{m}/x2" for m in methods]),
            rrb.TimeSeriesView(name="torque tau, tau_hat (N m)", origin=p or "/",
                               contents=[f"{p}/remote/tau", f"{p}/smdo/tau_hat"]),
            rrb.TimeSeriesView(name="angle error eps1 (rad)", origin=p or "/",
                               contents=[f"{p}/local/{m}/eps1" for m in methods]),
            rrb.TimeSeriesView(name="velocity error eps2 (rad/s)", origin=p or "/",
                               contents=[f"{p}/local/{m}/eps2" for m in methods]),
            rrb.TimeSeriesView(name="SMDO error e2", origin=p or "/",
                               contents=[f"{p}/smdo/e2"]),
        ]
        tabs.append(rrb.Vertical(rrb.Grid(*views, grid_columns=2),
                                 rrb.TextLogView(name="events", origin=f"{p}/events"),
                                 row_shares=[5, 1], name=res.label or "run"))
    root = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    return rrb.Blueprint(root, rrb.TimePanel(state="collapsed"), collapse_panels=False)


def log_results(rec: rr.RecordingStream, results: list[CaseResult]) -> None:
    """Log every case, each under its own prefix when there are several."""
    for res in results:
        log_case(rec, res, case_path(res.label))
