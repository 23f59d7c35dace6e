"""Rerun logging of a run: time series and a 3D view, streamed chunk by chunk.

Everything goes out with ``rr.send_columns`` (a few calls per entity and
send), never per-step ``rr.log``.  The same :class:`RerunLogger` serves a live
run (called after every small chunk; it sends about ten times a second, so
the plots grow as the run goes) and a batch run, and logs the same data
either way: which samples are logged depends on their global index
(``i % log.every == 0``), not on the chunking.

Entity layout, one entity per quantity and joint (``<case>/`` prefixes every
path when a scenario has several cases)::

    remote/q/<j>  remote/qd/<j>  remote/q_ref/<j>  remote/tau/<j>     the plant
    smdo/tau_hat/<j>  smdo/eta_hat/<j>  smdo/e2/<j>                   the torque estimator
    channel/q_d/<j>  channel/qd_d/<j>  channel/eta_d/<j>              what arrived, from t = d
    local/<m>/x1/<j>  local/<m>/x2/<j>  local/<m>/eps1/<j>  local/<m>/eps2/<j>
    params/<m>/<p>  params/<m>/<p>/true                               what <m> identifies
    world/true  world/received  world/ref  world/<m>                 3D arms (line strips)
    world/<arm>/joints                                                their joints (points)
    events                                                            text log

``e2 = eta - etahat`` with ``eta = k^-1 M^-1(q) tau`` of the true plant.
``params/<m>/<p>`` is the value of parameter ``p`` (``pi0``, ``kp_0``, ...: the
first word of the observer's ``parameter_names``) that method ``m`` has in use
at each step, in its physical unit, and ``params/<m>/<p>/true`` the remote's
true value beside it, a thin black line (black is the truth everywhere here).
Physical values rather than identified/true ratios: the units stay readable,
the nominal start shows where it is, and a truth of 0 (gravity off) has no
ratio.
Arms are drawn from MuJoCo's body poses (``mj_kinematics``), so any serial
MJCF arm draws correctly: the true arm and the reference from the remote's
``robot.mjcf``, what arrived and the estimates from the local side's model
(``nominal.mjcf``, else ``robot.mjcf``).
"""

from __future__ import annotations

import functools
import re
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from telerecon.config import Config
from telerecon.engine import Case, LocalChunk, RemoteChunk
from telerecon.jit import njit
from telerecon.logthread import kept_count
from telerecon.palette import (
    E2_COLOR,
    RECEIVED_COLOR,
    REF_COLOR,
    SMDO_COLOR,
    TRUE_COLOR,
    method_colors,
)
from telerecon.robot import MujocoModel, compile_model, load_spec
from telerecon.robot.mjc import address, call2
from telerecon.robot.nominal import nominal_mjcf


def case_path(label: str) -> str:
    """Entity-path prefix of a case: ``channel.delay=1.0`` becomes ``delay_1.0``."""
    parts = []
    for item in label.split(","):
        key, _, value = item.partition("=")
        parts.append(f"{key.rsplit('.', 1)[-1]}_{value}" if value else key)
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", "__".join(parts))


def sim_time(t: np.ndarray) -> rr.TimeColumn:
    """The ``sim_time`` index column for times ``t`` (s).

    Rounded to whole nanoseconds here: given float seconds, TimeColumn
    truncates, which puts about 1 % of the samples 1 ns early.
    """
    ns = np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)
    return rr.TimeColumn("sim_time", duration=ns.astype("timedelta64[ns]"))


def _strips(pts: np.ndarray) -> pa.Array:
    """(N, k, 3) points as N line strips, built as Arrow directly.

    Rerun's own conversion walks the strips in Python, which costs more than
    the kinematics that made them.
    """
    n, k = pts.shape[:2]
    typ = rr.components.LineStrip3DBatch._ARROW_DATATYPE
    flat = pa.array(np.ascontiguousarray(pts, dtype=np.float32).reshape(-1), pa.float32())
    inner = pa.FixedSizeListArray.from_arrays(flat, type=typ.value_type)
    offsets = pa.array(np.arange(0, n * k + 1, k, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, inner, type=typ)


@njit(cache=True, nogil=True)  # the logging thread lets the tick run meanwhile
def _fk_batch(kinematics, m_addr, d_addr, qpos, xpos, site_xpos, tip, q, out):  # pragma: no cover
    """Body origins (and the tip site) for each row of q, through MuJoCo's mj_kinematics."""
    nbody = xpos.shape[0]
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            qpos[j] = q[i, j]
        call2(kinematics, m_addr, d_addr)
        for b in range(1, nbody):
            for c in range(3):
                out[i, b - 1, c] = xpos[b, c]
        if tip >= 0:
            for c in range(3):
                out[i, nbody - 1, c] = site_xpos[tip, c]


class ArmKinematics:
    """Joint and tip positions of a serial MJCF arm, from MuJoCo's body poses.

    ``mjcf`` is the file drawn: the remote's ``robot.mjcf`` when None (the true
    arm); the local side's arms are drawn from :func:`nominal_mjcf`.
    """

    def __init__(self, cfg: Config, mjcf: str | None = None) -> None:
        mjcf = cfg.robot.mjcf if mjcf is None else mjcf
        self.model = compile_model(load_spec(mjcf), cfg.sim.gravity, cfg.sim.dt)
        self.data = mujoco.MjData(self.model)
        tip = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tip")
        self.tip = tip if tip >= 0 else None
        self.joint_names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j)
                            or f"q{j}" for j in range(self.model.njnt)]

    def points(self, q: np.ndarray) -> np.ndarray:
        """(N, bodies [+ tip], 3): the chain base ... tip for each row of ``q``."""
        m, d = self.model, self.data
        nb = m.nbody - 1 + (self.tip is not None)
        out = np.empty((len(q), nb, 3))
        kin = address("mj_kinematics")
        if kin is not None:
            _fk_batch(kin, m._address, d._address, d.qpos, d.xpos, d.site_xpos,
                      -1 if self.tip is None else self.tip, np.ascontiguousarray(q, float), out)
            return out
        for i, qi in enumerate(q):
            d.qpos[:] = qi
            mujoco.mj_kinematics(m, d)
            out[i, : m.nbody - 1] = d.xpos[1:]
            if self.tip is not None:
                out[i, -1] = d.site_xpos[self.tip]
        return out


def joint_names(cfg: Config) -> list[str]:
    """The joints' names every entity path and panel of ``cfg`` uses, remote and local
    alike (eps1 = q - x1 pairs them): the nominal model's (:func:`nominal_mjcf`), the
    file both sides read; they are the robot's own unless ``nominal.mjcf`` is set."""
    return ArmKinematics(cfg, nominal_mjcf(cfg)).joint_names


def identified(cfg: Config) -> dict[str, tuple[tuple[str, ...], np.ndarray | None]]:
    """Per method of ``cfg`` that identifies parameters: their names, and the remote's
    true values (None where unknown), as the observers and their classes give them."""
    from telerecon.engine import _local_pipeline

    pipe = _local_pipeline(cfg)
    names, truth = pipe.parameter_names, pipe.parameter_truth
    return {m: (names[m], truth[m]) for m in names}


def param_parts(names: tuple[str, ...]) -> list[str]:
    """The entity-path part of each parameter: its name's first word, made path-safe
    (``kp[0] [N m/rad]`` is ``kp_0``), numbered where two would be the same."""
    out: list[str] = []
    for k, name in enumerate(names):
        part = re.sub(r"[^A-Za-z0-9_.-]+", "_", name.split()[0] if name.split() else "p")
        part = part.strip("_") or "p"
        out.append(part if part not in out else f"{part}_{k}")
    return out


@dataclass
class _CaseLog:
    prefix: str
    label: str
    config: Config
    #: the local side's arm (:func:`nominal_mjcf`): what arrived and the estimates are
    #: drawn with it, and its joint names are every path's
    kin: ArmKinematics
    joints: list[str]
    colors: dict[str, tuple[int, int, int]]
    #: per method that diverged, the time it did (s): its series end there (_send_rows)
    diverged: dict[str, float] = field(default_factory=dict)
    received_first: bool = False  #: the first sample has arrived (and its event is logged)
    buffer: list[dict[str, np.ndarray]] = field(default_factory=list)  #: kept rows not yet sent
    #: per method that identifies parameters: their names and the truth (see :func:`identified`)
    params: dict[str, tuple[tuple[str, ...], np.ndarray | None]] = field(default_factory=dict)
    buffered: int = 0  #: how many

    # The remote's rows (the true arm, the reference, e2 from the true plant) use the
    # remote's robot.mjcf, built when the first of them comes: a live local process
    # logs none and never reads the remote's file.
    @functools.cached_property
    def kin_true(self) -> ArmKinematics:
        """The remote's arm, ``robot.mjcf`` (the local one when nominal.mjcf is "")."""
        return self.kin if not self.config.nominal.mjcf else ArmKinematics(self.config)

    @functools.cached_property
    def plant(self) -> MujocoModel:
        """The true plant's model: its mass matrix gives eta for e2."""
        return MujocoModel(self.kin_true.model)


#: the share of a plot's width and height its legend covers: Rerun lists one line per
#: series, 17 px each, so in the default layout at 1920 x 1080 the five to eight lines of
#: an angle panel take a quarter of its width and 60 % of its height (docs/viewer.png)
LEGEND_BOX = (0.3, 0.6)
#: the corners a legend may take, best first when two hide as little: Rerun's own default
CORNERS = (rrb.Corner2D.RightTop, rrb.Corner2D.LeftTop, rrb.Corner2D.RightBottom,
           rrb.Corner2D.LeftBottom)


class LegendTally:
    """Where one time-series panel's curves leave room for its legend.

    Each series' envelope (its min and max) in ``BINS`` equal bins of sim time over
    ``[0, t_end]``: bounded memory whatever the run's length, and enough to tell
    which corner of the plot the curves cross least.  Rerun fits a panel's
    y-axis to its data and its time axis to the run, so the plot's box is the
    envelope's own range over ``[0, t_end]``.
    """

    BINS = 64

    def __init__(self, n_series: int, t_end: float) -> None:
        self.lo = np.full((n_series, self.BINS), np.inf)
        self.hi = np.full((n_series, self.BINS), -np.inf)
        self.t_end = t_end

    def add(self, k: int, t: np.ndarray, v: np.ndarray) -> None:
        """Series ``k``'s samples ``v`` at sim times ``t`` (s)."""
        ok = np.isfinite(v)
        b = np.clip((t[ok] * (self.BINS / self.t_end)).astype(np.int64), 0, self.BINS - 1)
        np.minimum.at(self.lo[k], b, v[ok])
        np.maximum.at(self.hi[k], b, v[ok])

    def occupancy(self, box: tuple[float, float] = LEGEND_BOX) -> dict[rrb.Corner2D, float]:
        """Per corner, how much curve the legend's box would hide: the mean over its
        time bins of the summed share of its height each series' envelope covers."""
        seen = self.lo <= self.hi
        if not seen.any():
            return dict.fromkeys(CORNERS, 0.0)
        y0, y1 = self.lo[seen].min(), self.hi[seen].max()
        span = (y1 - y0) or 1.0
        pad = 0.01  # a line is drawn a few pixels wide: 2 % of the height at least
        lo = np.where(seen, (self.lo - y0) / span - pad, 0.0)
        hi = np.where(seen, (self.hi - y0) / span + pad, 0.0)
        w, h = box
        mid = (np.arange(self.BINS) + 0.5) / self.BINS
        out = {}
        for c in CORNERS:
            right = c in (rrb.Corner2D.RightTop, rrb.Corner2D.RightBottom)
            top = c in (rrb.Corner2D.RightTop, rrb.Corner2D.LeftTop)
            cols = mid > 1 - w if right else mid < w
            ylo, yhi = (1 - h, 1.0) if top else (0.0, h)
            cover = np.clip(np.minimum(hi, yhi) - np.maximum(lo, ylo), 0.0, None) / h
            out[c] = float(np.where(seen, cover, 0.0)[:, cols].sum(axis=0).mean())
        return out

    def corner(self) -> rrb.Corner2D:
        """The corner that hides the least (the first of :data:`CORNERS` on a tie)."""
        occ = self.occupancy()
        return min(CORNERS, key=lambda c: occ[c])


class Kept(NamedTuple):
    """One live chunk's kept rows (copies; None: none kept) and the event it brings
    (``(t, text)``, or None), taken on the tick thread and logged by :meth:`RerunLogger.take`."""

    rows: dict[str, np.ndarray] | None
    event: tuple[float, str] | None = None

    @property
    def samples(self) -> int:
        return 0 if self.rows is None else len(self.rows["t"])


def _shade(c: tuple[int, int, int], j: int) -> tuple[int, int, int]:
    # later joints a lighter shade of the same hue, so a method keeps its colour
    f = min(0.6, 0.35 * j)
    return tuple(int(x + (255 - x) * f) for x in c)


class RerunLogger:
    """Logs chunks of a run to a recording stream as they come.

    The kept samples (every ``log.every``-th, by global index) are buffered and
    sent in a few large chunks: Rerun stores every ``send_columns`` call as a
    chunk of its own, so sending every 0.1 s chunk of a live run made a
    100 s run take 20 times as long and its file 5 times as large.  Only the
    kept samples are buffered, at most ``max_rows`` of them per case, so
    memory does not grow with the run's length.

    Parameters
    ----------
    rec : rerun.RecordingStream
        Where to log.
    cases : list of Case
        The scenario's cases, in run order.
    interval_s : float or None
        Live sinks: send what is buffered at most this often (s of wall-clock
        time), once it holds ``live_rows`` kept samples or ``max_wait_s`` has
        passed, so the plots grow as the run goes.  Each send is one Rerun
        chunk per series, about 500 bytes of framing, so a chunk of a few
        samples is mostly framing: on a run paced to wall-clock time, sends
        at 10 Hz (10 samples each at ``log.every = 10``) made the stream
        2.9 times the size of the saved file, 50 samples (0.5 s) 1.7 times,
        100 samples (1 s, the default) 1.3 times.  None: send only when
        ``max_rows`` are buffered, and at :meth:`flush`.
    live_rows, max_wait_s : int, float
        See ``interval_s``.
    max_rows : int
        Send a case's buffer once it holds this many kept samples.
    """

    def __init__(self, rec: rr.RecordingStream, cases: list[Case],
                 interval_s: float | None = None, max_rows: int = 20_000,
                 live_rows: int = 100, max_wait_s: float = 1.0,
                 clock=time.perf_counter) -> None:
        self.rec = rec
        self.cases = cases
        self.interval_s, self.max_rows, self.clock = interval_s, max_rows, clock
        self.live_rows, self.max_wait_s = live_rows, max_wait_s
        self._last = clock()
        many = len(cases) > 1
        self.logs: list[_CaseLog] = []
        for c in cases:
            kin = ArmKinematics(c.config, nominal_mjcf(c.config))
            prefix = f"{case_path(c.label)}/" if many else ""
            self.logs.append(_CaseLog(prefix, c.label if many else "", c.config, kin,
                                      kin.joint_names, method_colors(c.config.local.methods),
                                      params=identified(c.config)))
        for cl in self.logs:
            self._log_styles(cl)
        # per panel, where its curves leave room for the legend (legend_corners)
        self._tallies: dict[tuple[str, str], LegendTally] = {}
        self._series: dict[str, list[tuple[LegendTally, int]]] = {}
        for cl in self.logs:
            pre = cl.prefix.rstrip("/")
            for name, paths in _panel_specs(pre, cl.config, cl.joints, cl.params):
                tally = self._tallies[pre, name] = LegendTally(len(paths), cl.config.sim.T)
                for k, path in enumerate(paths):
                    self._series.setdefault(path.lstrip("/"), []).append((tally, k))

    def estimated_bytes(self) -> int:
        """About how large the recording will be (bytes), from what one kept step costs.

        Fitted to files saved at ``log.every = 10`` (within 2 % for the
        two-link arm with one and three methods, and the 7-DOF arm with
        five): 24 bytes per scalar series and kept step, and 24 + 20 per point
        for each arm drawn.  At ``log.every = 1`` files are about 10 % smaller
        (closer samples compress better).  A method that diverges logs only up to
        its divergence, so with one the file is smaller still: this is a bound.
        """
        total = 0
        for cl in self.logs:
            cfg, n, m = cl.config, len(cl.joints), len(cl.config.local.methods)
            rows = -(-cfg.steps // cfg.log.every)
            true = cl.kin_true.model.nbody - 1 + (cl.kin_true.tip is not None)
            local = cl.kin.model.nbody - 1 + (cl.kin.tip is not None)
            npar = sum(len(names) for names, _ in cl.params.values())
            # the true arm and the reference on the remote's model; what arrived and each
            # method's estimate on the local one
            total += rows * (24 * (10 * n + 4 * m * n + 1 + 2 * npar)
                             + 2 * (24 + 20 * true) + (1 + m) * (24 + 20 * local))
        return total

    # ------------------------------------------------------------------ styles

    def _series_style(self, path: str, name: str, color) -> None:
        self.rec.log(path, rr.SeriesLines(names=[name], colors=[color]), static=True)

    def _log_styles(self, cl: _CaseLog) -> None:
        p, tag = cl.prefix, (f" [{cl.label}]" if cl.label else "")
        for j, jn in enumerate(cl.joints):
            self._series_style(f"{p}remote/q/{jn}", f"q_{jn}{tag}", _shade(TRUE_COLOR, j))
            self._series_style(f"{p}remote/qd/{jn}", f"qd_{jn}{tag}", _shade(TRUE_COLOR, j))
            self._series_style(f"{p}remote/q_ref/{jn}", f"q_ref_{jn}{tag}", REF_COLOR)
            self._series_style(f"{p}remote/tau/{jn}", f"tau_{jn}{tag}", _shade(TRUE_COLOR, j))
            self._series_style(f"{p}smdo/tau_hat/{jn}", f"tau_hat_{jn}{tag}", SMDO_COLOR)
            self._series_style(f"{p}smdo/eta_hat/{jn}", f"eta_hat_{jn}{tag}", SMDO_COLOR)
            self._series_style(f"{p}smdo/e2/{jn}", f"e2_{jn}{tag}", _shade(E2_COLOR, j))
            self._series_style(f"{p}channel/q_d/{jn}", f"q_{jn}(t-d){tag}", RECEIVED_COLOR)
            self._series_style(f"{p}channel/qd_d/{jn}", f"qd_{jn}(t-d){tag}", RECEIVED_COLOR)
            self._series_style(f"{p}channel/eta_d/{jn}", f"eta_hat_{jn}(t-d){tag}",
                               RECEIVED_COLOR)
            for m in cl.config.local.methods:
                c = cl.colors[m]
                for q in ("x1", "x2", "eps1", "eps2"):
                    self._series_style(f"{p}local/{m}/{q}/{jn}", f"{q}_{jn} {m}{tag}", c)
        self._series_style(f"{p}channel/age", f"age of the sample in use (s){tag}",
                           RECEIVED_COLOR)
        for m, (names, truth) in cl.params.items():
            for part, name in zip(param_parts(names), names, strict=True):
                path = f"{p}params/{m}/{part}"
                self.rec.log(path, rr.SeriesLines(names=[f"{name} {m}{tag}"],
                                                  colors=[cl.colors[m]], widths=[2.0]),
                             static=True)
                if truth is not None:
                    self.rec.log(f"{path}/true", rr.SeriesLines(
                        names=[f"{name} true{tag}"], colors=[TRUE_COLOR], widths=[1.0]),
                        static=True)
        arms = [("true", TRUE_COLOR, 255, 0.012), ("received", RECEIVED_COLOR, 110, 0.010),
                ("ref", REF_COLOR, 200, 0.003)]
        arms += [(m, cl.colors[m], 160, 0.008) for m in cl.config.local.methods]
        for name, color, alpha, radius in arms:
            rgba = [*color, alpha]
            self.rec.log(f"{p}world/{name}", rr.LineStrips3D.from_fields(
                colors=[rgba], radii=[radius]), static=True)
            self.rec.log(f"{p}world/{name}/joints", rr.Points3D.from_fields(
                colors=[rgba], radii=[radius * 1.8]), static=True)

    # ------------------------------------------------------------------ data

    def legend_corners(self) -> dict[tuple[str, str], rrb.Corner2D]:
        """Per panel (case prefix, panel name), the corner whose legend hides the least
        of what was logged so far (:class:`LegendTally`)."""
        return {key: tally.corner() for key, tally in self._tallies.items()}

    def final_blueprint(self) -> rrb.Blueprint:
        """:func:`blueprint` with every legend where the logged curves leave room, and
        every time axis over the whole run."""
        t_end = max(c.config.sim.T for c in self.cases)
        return blueprint(self.cases, self.logs[0].joints, Fit(self.legend_corners(), t_end))

    def _send(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        for tally, k in self._series.get(path, ()):
            tally.add(k, t, values)
        rr.send_columns(path, indexes=[sim_time(t)],
                        columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values)),
                        recording=self.rec)

    def _send_joints(self, path: str, t: np.ndarray, values: np.ndarray,
                     joints: list[str]) -> None:
        for j, jn in enumerate(joints):
            self._send(f"{path}/{jn}", t, values[:, j])

    def _send_arm(self, path: str, t: np.ndarray, pts: np.ndarray) -> None:
        n, nb = pts.shape[:2]
        idx = [sim_time(t)]
        rr.send_columns(path, indexes=idx, columns=rr.LineStrips3D.columns(
            strips=_strips(pts)).partition(np.ones(n, dtype=np.int64)), recording=self.rec)
        rr.send_columns(f"{path}/joints", indexes=idx, columns=rr.Points3D.columns(
            positions=pts.reshape(-1, 3)).partition(np.full(n, nb)), recording=self.rec)

    def on_chunk(self, case: int, start: int, remote: RemoteChunk, local: LocalChunk) -> None:
        """Take one chunk of case ``case`` whose first sample has global index ``start``."""
        cl = self.logs[case]
        self._events(cl, start, remote, local)
        # copies of the kept rows only (_keep selects them): the engine's chunk is not held
        self._keep(cl, start, {
            "t": remote.t, "q": remote.q, "qd": remote.qd, "q_ref": remote.q_ref,
            "tau": remote.tau, "tau_hat": remote.tau_hat, "eta_hat": remote.eta_hat,
            "valid": local.valid, "q_d": local.q_d, "qd_d": local.qd_d,
            "eta_d": local.eta_d, "age": local.age,
            **{f"x1/{m}": x for m, x in local.x1.items()},
            **{f"x2/{m}": x for m, x in local.x2.items()},
            **self._param_rows(cl, local)})

    @staticmethod
    def _param_rows(cl: _CaseLog, local: LocalChunk) -> dict[str, np.ndarray]:
        # every chunk has the same keys (the buffer concatenates them): a method whose
        # observer failed logs NaN, a gap, from then on
        n = len(local.valid)
        return {f"params/{m}": local.params[m] if m in local.params
                else np.full((n, len(names)), np.nan) for m, (names, _) in cl.params.items()}

    def flush(self) -> None:
        """Send everything buffered (call once after the run)."""
        for cl in self.logs:
            self._flush_case(cl)
        self._last = self.clock()

    def _flush_case(self, cl: _CaseLog) -> None:
        if not cl.buffer:
            return
        parts, cl.buffer, cl.buffered = cl.buffer, [], 0
        rows = parts[0] if len(parts) == 1 else {
            k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        for lo in range(0, len(rows["t"]), self.max_rows):
            self._send_rows(cl, {k: v[lo:lo + self.max_rows] for k, v in rows.items()})

    def _send_rows(self, cl: _CaseLog, r: dict[str, np.ndarray]) -> None:
        # a live process logs only its own side (its rows lack the other's keys); the
        # errors eps need both and come from whoever has both
        cfg = cl.config
        p, J = cl.prefix, cl.joints
        t = r["t"]
        if "q" in r:
            q = r["q"]
            self._send_joints(f"{p}remote/q", t, q, J)
            self._send_joints(f"{p}remote/qd", t, r["qd"], J)
            self._send_joints(f"{p}remote/q_ref", t, r["q_ref"], J)
            self._send_joints(f"{p}remote/tau", t, r["tau"], J)
            self._send_joints(f"{p}smdo/tau_hat", t, r["tau_hat"], J)
            self._send_joints(f"{p}smdo/eta_hat", t, r["eta_hat"], J)
            M = cl.plant.mass_matrix_batch(q)
            eta = np.linalg.solve(M, r["tau"][..., None])[..., 0] / cfg.smdo.k
            self._send_joints(f"{p}smdo/e2", t, eta - r["eta_hat"], J)
            self._send_arm(f"{p}world/true", t, cl.kin_true.points(q))
            self._send_arm(f"{p}world/ref", t, cl.kin_true.points(r["q_ref"]))
        if "valid" in r:
            # Before the first arrival nothing was received: leave those samples out
            # rather than draw zeros that were never sent.
            got = r["valid"]
            if got.any():
                tg = t[got]
                self._send_joints(f"{p}channel/q_d", tg, r["q_d"][got], J)
                self._send_joints(f"{p}channel/qd_d", tg, r["qd_d"][got], J)
                self._send_joints(f"{p}channel/eta_d", tg, r["eta_d"][got], J)
                self._send_arm(f"{p}world/received", tg, cl.kin.points(r["q_d"][got]))
                self._send(f"{p}channel/age", tg, r["age"][got] * cfg.sim.dt)
        if "operator_q_r" in r:
            self._send_joints(f"{p}operator/q_r", t, r["operator_q_r"], J)
        for m in (k[3:] for k in r if k.startswith("x1/")):
            # a method's series end where it diverged (the event says when): its estimate
            # beyond that runs off to several rad and would squash every other curve
            keep = slice(None) if m not in cl.diverged else t < cl.diverged[m]
            tm, x1s, x2s = t[keep], r[f"x1/{m}"][keep], r[f"x2/{m}"][keep]
            if not len(tm):
                continue
            if "valid" in r:
                self._send_joints(f"{p}local/{m}/x1", tm, x1s, J)
                self._send_joints(f"{p}local/{m}/x2", tm, x2s, J)
                self._send_arm(f"{p}world/{m}", tm, cl.kin.points(x1s))
            if "q" in r:
                self._send_joints(f"{p}local/{m}/eps1", tm, r["q"][keep] - x1s, J)
                self._send_joints(f"{p}local/{m}/eps2", tm, r["qd"][keep] - x2s, J)
        for m in (k[7:] for k in r if k.startswith("params/")):
            names, truth = cl.params[m]
            vals = r[f"params/{m}"]
            for k, part in enumerate(param_parts(names)):
                self._send(f"{p}params/{m}/{part}", t, vals[:, k])
                if truth is not None:  # the same rows: a flat line under the estimate
                    self._send(f"{p}params/{m}/{part}/true", t, np.full(len(t), truth[k]))

    # ------------------------------------------------------------------ live: one side each

    def _select(self, cl: _CaseLog, start: int, rows: dict[str, np.ndarray]
                ) -> dict[str, np.ndarray] | None:
        """The kept rows (global index ``start + i``) of one side's chunk, as copies (None:
        none kept): what is logged does not depend on how the run was chunked."""
        n = len(rows["t"])
        sel = (start + np.arange(n)) % cl.config.log.every == 0
        return {k: v[sel] for k, v in rows.items()} if sel.any() else None

    def kept_count(self, start: int, m: int) -> int:
        """:func:`kept_count` of this logger's ``log.every``."""
        return kept_count(self.logs[0].config.log.every, start, m)

    def _keep(self, cl: _CaseLog, start: int, rows: dict[str, np.ndarray]) -> None:
        """Buffer the kept rows (global index ``start + i``) of one side's chunk."""
        self._buffer(cl, self._select(cl, start, rows))

    def _buffer(self, cl: _CaseLog, kept: dict[str, np.ndarray] | None) -> None:
        if kept is not None:
            cl.buffer.append(kept)
            cl.buffered += len(kept["t"])
            if cl.buffered >= self.max_rows:
                self._flush_case(cl)
        if self.interval_s is not None:
            waited = self.clock() - self._last
            if waited >= self.max_wait_s or (waited >= self.interval_s and cl.buffered
                                              >= self.live_rows):
                self.flush()

    # A live process logs in two halves (telerecon.logthread): the tick thread takes the
    # kept rows of its chunk (copies, a few per 50 ticks: *_rows), the logging thread
    # buffers and sends them (take).  on_remote and on_local do both at once.

    def remote_rows(self, start: int, remote: RemoteChunk) -> Kept:
        """The kept rows of the live remote's chunk (ticks ``start`` ...), to :meth:`take`."""
        return Kept(self._select(self.logs[0], start, {
            "t": remote.t, "q": remote.q, "qd": remote.qd, "q_ref": remote.q_ref,
            "tau": remote.tau, "tau_hat": remote.tau_hat, "eta_hat": remote.eta_hat}))

    def local_rows(self, t: np.ndarray, local: LocalChunk, q_ref: np.ndarray | None = None
                   ) -> Kept:
        """The kept rows of the live local side's chunk at sim times ``t``, to :meth:`take`
        (with the first arrival's event, once)."""
        cl = self.logs[0]
        start = int(round(t[0] / cl.config.sim.dt))
        event = None
        got = np.flatnonzero(local.valid)
        if not cl.received_first and got.size:
            cl.received_first = True
            i = got[0]
            tt, age = float(t[i]), float(local.age[i]) * cl.config.sim.dt
            event = (tt, f"first sample received at t = {tt:g} s (sent at t = "
                     f"{tt - age:g} s)")
        rows = {"t": t, "valid": local.valid, "q_d": local.q_d, "qd_d": local.qd_d,
                "eta_d": local.eta_d, "age": local.age,
                **{f"x1/{m}": x for m, x in local.x1.items()},
                **{f"x2/{m}": x for m, x in local.x2.items()},
                **self._param_rows(cl, local)}
        if q_ref is not None:
            rows["operator_q_r"] = q_ref
        return Kept(self._select(cl, start, rows), event)

    def take(self, kept: Kept) -> None:
        """Log what :meth:`remote_rows` or :meth:`local_rows` kept: its event, then its rows
        into the buffer (sent about once a second, ``interval_s``)."""
        cl = self.logs[0]
        if kept.event is not None:
            self._event(cl, *kept.event, "INFO")
        self._buffer(cl, kept.rows)

    def on_remote(self, start: int, remote: RemoteChunk) -> None:
        """The live remote's chunk (ticks ``start`` ...): the plant and the SMDO."""
        self.take(self.remote_rows(start, remote))

    def on_local(self, t: np.ndarray, local: LocalChunk, q_ref: np.ndarray | None = None
                 ) -> None:
        """The live local side's chunk at sim times ``t``: what arrived and the estimates."""
        self.take(self.local_rows(t, local, q_ref))

    def on_remote_parts(self, start: int, m: int, build) -> None:
        """:meth:`on_remote` of the chunk ``build()`` joins (``m`` ticks from ``start``;
        QueuedLogger's call, which joins it on the logging thread)."""
        self.on_remote(start, build())

    def on_local_parts(self, start: int, m: int, build) -> None:
        """:meth:`on_local` of the ``(t, chunk, q_ref)`` that ``build()`` makes."""
        self.on_local(*build())

    def link_event(self, t: float, down: bool, max_age_s: float) -> None:
        """The link went down (no sample younger than ``max_age_s``) or came back."""
        cl = self.logs[0]
        if down:
            self._event(cl, t, f"link down at t = {t:.3f} s: the newest sample is older than "
                        f"local.max_age = {max_age_s:g} s; the observers run on their models",
                        "WARN")
        else:
            self._event(cl, t, f"link up again at t = {t:.3f} s", "INFO")
        self.rec.set_time("sim_time", duration=np.timedelta64(round(t * 1e9), "ns"))
        self.rec.log(f"{cl.prefix}channel/link_up", rr.Scalars(0.0 if down else 1.0))
        self.rec.reset_time()

    def on_errors(self, start: int, t: np.ndarray, q: np.ndarray, qd: np.ndarray,
                  x1: dict[str, np.ndarray], x2: dict[str, np.ndarray]) -> None:
        """eps1, eps2 of a live run, aligned after it (the local side never had the truth)."""
        rows = {"t": t, "q": q, "qd": qd, **{f"x1/{m}": v for m, v in x1.items()},
                **{f"x2/{m}": v for m, v in x2.items()}}
        cl = self.logs[0]
        J, p = cl.joints, cl.prefix
        n = len(t)
        sel = (start + np.arange(n)) % cl.config.log.every == 0
        for m in x1:
            # as in a run: the errors of a method that diverged end where it did
            self._diverges(cl, m, t, q, rows[f"x1/{m}"])
            keep = sel & (t < cl.diverged.get(m, np.inf))
            self._send_joints(f"{p}local/{m}/eps1", t[keep], (q - rows[f"x1/{m}"])[keep], J)
            self._send_joints(f"{p}local/{m}/eps2", t[keep], (qd - rows[f"x2/{m}"])[keep], J)

    def _event(self, cl: _CaseLog, t: float, text: str, level: str) -> None:
        self.rec.set_time("sim_time", duration=np.timedelta64(round(t * 1e9), "ns"))
        self.rec.log(f"{cl.prefix}events", rr.TextLog(text, level=level))
        self.rec.reset_time()

    def _events(self, cl: _CaseLog, start: int, remote: RemoteChunk,
                local: LocalChunk) -> None:
        cfg = cl.config
        # the first arrival as the channel delivered it: at d on a constant link, whenever
        # the first packet made it on a lossy or jittery one
        got = np.flatnonzero(local.valid)
        if not cl.received_first and got.size:
            cl.received_first = True
            i = got[0]
            t, age = float(remote.t[i]), float(local.age[i]) * cfg.sim.dt
            self._event(cl, t, f"first sample received at t = {t:g} s (sent at t = "
                        f"{t - age:g} s)", "INFO")
        for m, x1 in local.x1.items():
            self._diverges(cl, m, remote.t, remote.q, x1)

    def _diverges(self, cl: _CaseLog, m: str, t: np.ndarray, q: np.ndarray,
                  x1: np.ndarray) -> None:
        """Note when method ``m`` first diverged over these rows (the same rule as the
        metrics: any joint's angle error beyond the threshold), with its event, once."""
        if m in cl.diverged:
            return
        bad = np.flatnonzero(np.any(~(np.abs(q - x1) <= cl.config.metrics.diverge_threshold),
                                    axis=1))
        if bad.size:
            cl.diverged[m] = float(t[bad[0]])
            self._event(cl, cl.diverged[m], f"{m} diverged at t = {cl.diverged[m]:.3f} s; "
                        "its series end there", "WARN")


# ---------------------------------------------------------------------- blueprint


def _case_specs(prefix: str, cfg: Config, joints: list[str]) -> list[tuple[str, list[str]]]:
    """``(panel name, entity paths)`` of a case's time-series panels."""
    p = f"/{prefix}".rstrip("/")
    ms = cfg.local.methods
    specs = []
    for jn in joints:
        specs.append((f"angle {jn}: q, x1, q(t-d) (rad)",
                      [f"{p}/remote/q/{jn}", f"{p}/remote/q_ref/{jn}", f"{p}/channel/q_d/{jn}"]
                      + [f"{p}/local/{m}/x1/{jn}" for m in ms]))
    for jn in joints:
        specs.append((f"velocity {jn}: qd, x2 (rad/s)",
                      [f"{p}/remote/qd/{jn}", f"{p}/channel/qd_d/{jn}"]
                      + [f"{p}/local/{m}/x2/{jn}" for m in ms]))
    for jn in joints:
        specs.append((f"torque {jn}: tau, tau_hat (N m)",
                      [f"{p}/remote/tau/{jn}", f"{p}/smdo/tau_hat/{jn}"]))
    for q, unit in (("eps1", "rad"), ("eps2", "rad/s")):
        for jn in joints:
            specs.append((f"{q} {jn} ({unit})", [f"{p}/local/{m}/{q}/{jn}" for m in ms]))
    return specs


def _params_specs(prefix: str, cfg: Config, params: dict | None = None
                  ) -> list[tuple[str, list[str]]]:
    """``(panel name, entity paths)``: one panel per identified parameter, each method's
    value and the truth (none when no method of the case identifies any).  ``params``:
    :func:`identified` of ``cfg`` where the caller has it (it builds the local side)."""
    p = f"/{prefix}".rstrip("/")
    panels: dict[str, list[str]] = {}
    for m, (names, truth) in (identified(cfg) if params is None else params).items():
        for part, name in zip(param_parts(names), names, strict=True):
            paths = panels.setdefault(name, [])
            paths.append(f"{p}/params/{m}/{part}")
            if truth is not None:
                paths.append(f"{p}/params/{m}/{part}/true")
    return [(f"{name}: identified, true", paths) for name, paths in panels.items()]


@dataclass(frozen=True)
class Fit:
    """What a finished run's blueprint knows: each panel's legend corner, keyed by
    (case prefix, panel name) (:meth:`RerunLogger.legend_corners`), and the run's
    end (s), so every time axis shows the whole run rather than follow the last
    samples as they came."""

    corners: dict[tuple[str, str], rrb.Corner2D]
    t_end: float


def _series_view(prefix: str, name: str, contents: list[str], fit: Fit | None
                 ) -> rrb.TimeSeriesView:
    """One time-series panel; Rerun's default legend and time axis until ``fit``."""
    origin = f"/{prefix}".rstrip("/") or "/"
    if fit is None:
        return rrb.TimeSeriesView(name=name, origin=origin, contents=contents)
    whole = rr.encodings.TimeRange(start=rr.encodings.TimeRangeBoundary.absolute(seconds=0.0),
                                   end=rr.encodings.TimeRangeBoundary.absolute(
                                       seconds=fit.t_end))
    corner = fit.corners.get((prefix, name))
    return rrb.TimeSeriesView(name=name, origin=origin, contents=contents,
                              plot_legend=None if corner is None else rrb.PlotLegend(corner),
                              axis_x=rrb.TimeAxis(view_range=whole))


def _params_layout(prefix: str, cfg: Config, name: str, fit: Fit | None
                   ) -> rrb.Container | None:
    specs = _params_specs(prefix, cfg)
    if not specs:
        return None
    return rrb.Grid(*(_series_view(prefix, n, c, fit) for n, c in specs), name=name)


def _e2_spec(prefix: str, joints: list[str]) -> tuple[str, list[str]]:
    p = f"/{prefix}".rstrip("/")
    return ("SMDO error e2 = eta - eta_hat", [f"{p}/smdo/e2/{jn}" for jn in joints])


def _age_spec(prefix: str) -> tuple[str, list[str]]:
    return ("link: age of the sample in use (s)", [f"/{prefix}".rstrip("/") + "/channel/age"])


def _panel_specs(prefix: str, cfg: Config, joints: list[str], params: dict | None = None
                 ) -> list[tuple[str, list[str]]]:
    """Every time-series panel of a case's tabs: ``(name, entity paths)``."""
    return [*_case_specs(prefix, cfg, joints), _e2_spec(prefix, joints), _age_spec(prefix),
            *_params_specs(prefix, cfg, params)]


def _case_layout(prefix: str, cfg: Config, joints: list[str], name: str, fit: Fit | None
                 ) -> rrb.Container:
    p = f"/{prefix}".rstrip("/")
    left = rrb.Vertical(
        rrb.Spatial3DView(name="arm: true (solid), received (faded), reconstructed",
                          origin=f"{p}/world"),
        _series_view(prefix, *_e2_spec(prefix, joints), fit),
        _series_view(prefix, *_age_spec(prefix), fit),
        rrb.TextLogView(name="events", origin=f"{p}/events"),
        row_shares=[5, 2, 1, 1])
    grid = rrb.Grid(*(_series_view(prefix, n, c, fit)
                      for n, c in _case_specs(prefix, cfg, joints)), grid_columns=len(joints))
    return rrb.Horizontal(left, grid, column_shares=[2, 3], name=name)


def blueprint(cases: list[Case], joints: list[str] | None = None, fit: Fit | None = None
              ) -> rrb.Blueprint:
    """The default layout: the 3D arm beside one time-series panel per quantity and joint.

    With several cases, a first tab overlays every case's errors and arms, and
    each case has a tab of its own.  ``fit``, once the data is known
    (:meth:`RerunLogger.final_blueprint`), places each panel's legend and shows
    the whole run; without it, Rerun's defaults (legend at the top right).
    """
    joints = joints or ["a", "b"]
    if len(cases) == 1:
        root: rrb.Container = _case_layout("", cases[0].config, joints, "run", fit)
        # a tab of the identified parameters, only where a method identifies some
        params = _params_layout("", cases[0].config, "parameters", fit)
        if params is not None:
            root = rrb.Tabs(root, params)
    else:
        prefixes = [case_path(c.label) for c in cases]
        overlay = []
        for q, unit in (("eps1", "rad"), ("eps2", "rad/s")):
            for jn in joints:
                overlay.append(rrb.TimeSeriesView(
                    name=f"{q} {jn}, every case ({unit})", origin="/",
                    contents=[f"/{pre}/local/*/{q}/{jn}" for pre in prefixes]))
        compare = rrb.Horizontal(
            rrb.Spatial3DView(name="every case", origin="/",
                              contents=[f"/{pre}/world/**" for pre in prefixes]),
            rrb.Grid(*overlay, grid_columns=len(joints)), column_shares=[2, 3], name="compare")
        tabs = [compare]
        for pre, c in zip(prefixes, cases, strict=True):
            tabs.append(_case_layout(pre, c.config, joints, c.label, fit))
            params = _params_layout(pre, c.config, f"{c.label}: parameters", fit)
            if params is not None:
                tabs.append(params)
        root = rrb.Tabs(*tabs)
    return rrb.Blueprint(root, rrb.TimePanel(state="collapsed"), collapse_panels=True)


def blueprint_entities(cases: list[Case], joints: list[str]) -> list[str]:
    """Every entity path the time-series panels of the blueprint show."""
    many = len(cases) > 1
    out = []
    for c in cases:
        pre = case_path(c.label) if many else ""
        for _, contents in _panel_specs(pre, c.config, joints):
            out += contents
    return out
