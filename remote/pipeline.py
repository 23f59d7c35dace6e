"""The remote side assembled: plant and SMDO as one stage, built from a scenario.

:class:`RemotePipeline` depends on nothing local, so the engine computes its
trajectory once per remote config and reuses it for every case that differs
only in what the remote does not read.  What it reads is declared here, once:
:data:`READS` (config tables, whole) and :data:`FILES` (files whose content it
reads).  The pipeline is built from :func:`remote_view`, which holds those
tables and nothing else, so it cannot read an undeclared one; the cache key
(:func:`remote_inputs`, :func:`telerecon.cache.remote_key`) is made of the same
tables, so a field added to any of them is in the key without anyone adding it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from telerecon.channel import PacketChannel
from telerecon.remote.plant import W_BLOCK as W_ROWS
from telerecon.remote.plant import Plant
from telerecon.remote.reference import (
    FileReference,
    LaggedReference,
    PaperReference,
    SinesReference,
    load_reference_file,
)
from telerecon.remote.sensor import SENSOR_STREAM, Measured, Sensors
from telerecon.remote.smdo import SMDO
from telerecon.robot import resolve_mjcf
from telerecon.robot.nominal import build_nominal

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


#: Every part of a config the remote side reads (dotted table names), each read whole.
#: ``channel.forward`` is here because the commands reach the robot across it: the
#: trajectory depends on that link, not on the measurements' link (the rest of
#: ``channel``).  ``nominal`` is the SMDO's model.  A whole table, not a field list, so
#: a field added to one of these is read and keyed without anyone remembering to.
READS: tuple[str, ...] = ("sim", "robot", "controller", "reference", "disturbance", "sensor",
                          "smdo", "nominal", "channel.forward")


def _mjcf_file(v: Any) -> Path:
    return resolve_mjcf(v.robot.mjcf)


def _nominal_file(v: Any) -> Path | None:
    # the SMDO's model is built from it (build_nominal); "" is robot.mjcf, keyed above
    return resolve_mjcf(v.nominal.mjcf) if v.nominal.mjcf else None


def _reference_file(v: Any) -> Path | None:
    return Path(v.reference.file) if v.reference.kind == "file" else None


#: The files the remote side reads, by the key that names them, each from a
#: :func:`remote_view` (None when not read): their content is in the cache key, so
#: an edited robot, nominal model or reference file is a different trajectory.
FILES: dict[str, Callable[[Any], Path | None]] = {"robot.mjcf": _mjcf_file,
                                                   "nominal.mjcf": _nominal_file,
                                                   "reference.file": _reference_file}


def _table(cfg: Any, path: str) -> Any:
    return functools.reduce(getattr, path.split("."), cfg)


def remote_view(cfg: Config) -> SimpleNamespace:
    """The tables of :data:`READS` and nothing else, at their usual attribute paths.

    ``view.channel`` holds only ``forward``; reading ``view.local`` or
    ``view.channel.delay`` is an ``AttributeError``.  The tables are the
    config's own (not copies): a view costs nothing.
    """
    root = SimpleNamespace()
    for path in READS:
        *parents, leaf = path.split(".")
        node = root
        for p in parents:
            if not hasattr(node, p):
                setattr(node, p, SimpleNamespace())
            node = getattr(node, p)
        setattr(node, leaf, _table(cfg, path))
    return root


def remote_inputs(cfg: Config) -> dict[str, Any]:
    """Everything the remote trajectory of ``cfg`` depends on, as plain data.

    The tables of :data:`READS` (every field), the SHA-256 of each file of
    :data:`FILES` it reads, and :func:`code_digest`.  Equal inputs give the same
    trajectory bit for bit; that is what lets the engine, the sweeps and the
    cache simulate a plant once and observe it many times.
    """
    from telerecon.config import as_plain  # dataclasses.asdict's dict, faster

    view = remote_view(cfg)
    out: dict[str, Any] = {path: as_plain(_table(view, path)) for path in READS}
    files = {}
    for key, where in FILES.items():
        path = where(view)
        if path is not None:
            files[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    out["files"] = files
    out["code"] = code_digest()
    return out


@functools.cache
def code_digest() -> str:
    """A digest of the code a remote trajectory comes from: this package's remote,
    robot and channel modules and its compiled-loop set-up, and the versions of
    MuJoCo, numpy and numba.  A disk cache written by other code is not replayed."""
    import mujoco
    import numba

    from telerecon import channel, jit, robot

    h = hashlib.sha256()
    for v in (mujoco.__version__, np.__version__, numba.__version__):
        h.update(v.encode() + b"\0")
    folders = [Path(m.__file__).parent for m in (channel, robot)] + [Path(__file__).parent]
    for f in sorted(p for d in folders for p in d.glob("*.py")) + [Path(jit.__file__)]:
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


@dataclass
class RemoteChunk(Measured):
    """What the remote side produced over a chunk (all (N,) or (N, n))."""

    t: np.ndarray  #: sample times (s)
    q: np.ndarray  #: joint angles (rad)
    qd: np.ndarray  #: joint velocities (rad/s)
    tau: np.ndarray  #: torque held over each step, PD + disturbance (N m)
    q_ref: np.ndarray  #: the reference the PD followed (rad)
    w: np.ndarray  #: the disturbance part of tau (N m)
    eta_hat: np.ndarray  #: the SMDO's etahat
    tau_hat: np.ndarray  #: the SMDO's torque estimate (N m)
    qd_hat: np.ndarray  #: the SMDO's velocity estimate (rad/s)
    #: what the sensors measured (rad, rad/s): what the PD law and the SMDO used and what
    #: is sent; with perfect sensors ``q`` and ``qd`` themselves (the same arrays)
    q_m: np.ndarray | None = None
    qd_m: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array by field name; the measured ones only when they are not the true
        state's own (so a copy, a concatenation or a file holds them once)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(RemoteChunk)}
        if out["q_m"] is self.q and out["qd_m"] is self.qd:
            del out["q_m"], out["qd_m"]
        return out

    @staticmethod
    def concat(chunks: list[RemoteChunk]) -> RemoteChunk:
        if len(chunks) == 1:
            return chunks[0]
        # the measured fields once any chunk has its own (a perfect chunk's are its q, qd)
        names = set().union(*(c.arrays() for c in chunks))
        return RemoteChunk(**{k: np.concatenate([getattr(c, k) for c in chunks])
                              for k in names})

    def slice(self, sl: slice) -> RemoteChunk:
        """The samples ``sl`` of this chunk (views, no copy)."""
        return RemoteChunk(**{k: v[sl] for k, v in self.arrays().items()})


def sent_reference(cfg: Config) -> PaperReference | SinesReference | FileReference:
    """The reference the local side commands.

    ``kind = "file"`` reads ``reference.file`` once per path, modification time
    and size (:func:`~telerecon.remote.reference.load_reference_file`).
    """
    r = cfg.reference
    if r.kind == "sines":
        return SinesReference(tuple(r.offset), tuple(r.amplitude), tuple(r.omega),
                              tuple(r.phase))
    if r.kind == "file":
        return load_reference_file(r.file)
    return PaperReference(r.ramp_rate, r.ramp_end, r.amplitude_b, r.omega_b)


def commanded_reference(cfg: Config):
    """The reference as the remote receives it: delayed by the forward link, if at all."""
    ref = sent_reference(cfg)
    d_f = cfg.channel.forward.delay
    # the commands are ticks, sent at j dt and held from their arrival (LaggedReference)
    return LaggedReference(ref, d_f, cfg.sim.dt) if d_f > 0 else ref


class RemotePipeline:
    """Plant and SMDO: the remote side as one stage.

    Built from :func:`remote_view` of the config: it reads :data:`READS` and
    nothing else.  ``step(n)`` advances ``n`` steps and returns their
    :class:`RemoteChunk`.  Raises ``ValueError`` when the config does not fit
    the robot.
    """

    def __init__(self, cfg: Config) -> None:
        v = remote_view(cfg)
        self.cfg = v
        s = v.sim
        self.dt = s.dt
        sensors = Sensors(v.sensor, len(s.qd0), s.dt, s.qd0,
                          np.random.default_rng([s.seed, SENSOR_STREAM]))
        self.plant = Plant(
            v.robot.mjcf, s.dt, s.gravity, s.q0, s.qd0, v.controller.kp, v.controller.kd,
            commanded_reference(v), v.disturbance.amplitude, np.random.default_rng(s.seed),
            sensors=sensors)
        m = v.smdo
        self.smdo = SMDO(build_nominal(v), [m.lambda1, m.lambda2, m.lambda3, m.lambda4,
                                            m.lambda5], m.k, m.variant, s.dt, s.qd0)
        fwd = v.channel.forward
        self.forward = None
        if not fwd.is_constant:
            # commands cross a packet link of their own: the PD follows what has arrived,
            # and holds the first reference until then
            self.sent = sent_reference(v)
            model = fwd.link_model(s.dt)
            self.forward = PacketChannel(model, s.dt, model.default_max_age(s.dt) * 10,
                                         np.random.default_rng([s.seed, 0xF0F0]))
            self._k = 0

    def _received_reference(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        t = (self._k + np.arange(n)) * self.dt
        self._k += n
        q, qd = self.sent(t)
        rx = self.forward.step({"q": q, "qd": qd})
        q0, qd0 = self.sent(np.zeros(1))
        keep = rx["valid"][:, None]
        return np.where(keep, rx["q"], q0), np.where(keep, rx["qd"], qd0)

    @property
    def one_tick(self) -> bool:
        """Whether :meth:`step_one` runs (the compiled plant loop, perfect sensors)."""
        return self.plant.one_tick

    def fused_tick(self, payload: np.ndarray | None = None) -> FusedTick | None:
        """This pipeline's one-call tick (:class:`FusedTick`, writing the state datagram's
        payload into ``payload``), or None where it cannot run (see :mod:`.tick`)."""
        from telerecon.remote import tick

        model = self.smdo.model
        if not (self.plant.one_tick and tick.supported(model)
                and tick.fused_matches(model)):
            return None
        return FusedTick(self, payload)

    def step_one(self, q_r: np.ndarray, qd_r: np.ndarray) -> RemoteChunk:
        """One step under the received reference ``q_r``, ``qd_r`` (n,): :meth:`step`
        with ``n = 1`` and nothing allocated (the live remote's tick).  The chunk and its
        arrays are this pipeline's own, overwritten by the next call; the same numbers
        as :meth:`step` bit for bit.  Needs :attr:`one_tick`."""
        f = getattr(self, "_fused", False)
        if f is False:
            self._fused = f = self.fused_tick()
        if f is not None:
            n = self.plant.n
            f.ref[:n] = q_r
            f.ref[n:] = qd_r
            f.run(f.ref, 0.0, 0.0, 0.0, -1.0, f.no_truth, -1)
            return f.chunk
        c = getattr(self, "_one", None)
        if c is None:
            p, e = self.plant.buffers(), self.smdo.buffers()
            self._one = c = RemoteChunk(t=p.t, q=p.q, qd=p.qd, tau=p.tau, q_ref=p.q_ref, w=p.w,
                                        eta_hat=e.eta_hat, tau_hat=e.tau_hat, qd_hat=e.qd_hat,
                                        q_m=p.q_m, qd_m=p.qd_m)
            self._one_parts = (p, e)
        p, e = self._one_parts
        self.plant.step_one(q_r, qd_r, p)
        self.smdo.step_one(p.q_m, p.qd_m, e)
        return c

    def step(self, n: int, reference: tuple[np.ndarray, np.ndarray] | None = None
             ) -> RemoteChunk:
        """Advance ``n`` steps.  ``reference`` (q_r, qd_r), each (n, joints), is what the
        remote received over them (the live remote's commands); by default the
        scenario's reference, across the forward link as configured."""
        if reference is None and self.forward is not None:
            reference = self._received_reference(n)
        p = self.plant.step(n, reference)
        e = self.smdo.step(p.q_m, p.qd_m)  # the SMDO has what the sensors measured
        return RemoteChunk(t=p.t, q=p.q, qd=p.qd, tau=p.tau, q_ref=p.q_ref, w=p.w,
                           eta_hat=e.eta_hat, tau_hat=e.tau_hat, qd_hat=e.qd_hat, q_m=p.q_m,
                           qd_m=p.qd_m)


class FusedTick:
    """A pipeline's tick in one compiled call (:mod:`telerecon.remote.tick`): plant and
    SMDO one step, the state datagram's payload and the truth row written in place.

    :attr:`chunk` is the tick's :class:`RemoteChunk` (one-row views, overwritten by the
    next tick); :attr:`payload` the STATE payload (``4 + 4 n`` float64: t_sample, the
    echo and cmd_seq, which the caller keeps, then q, qd, eta_hat, tau_hat).  The same
    numbers as :meth:`RemotePipeline.step` bit for bit; the plant's and the SMDO's state
    are theirs, so ticks and chunks mix.
    """

    def __init__(self, pipe: RemotePipeline, payload: np.ndarray | None = None) -> None:
        from telerecon.remote import tick
        from telerecon.robot.dynamics import MASS_STAGES, TwoLinkModel
        from telerecon.robot.mjc import address

        p, e = pipe.plant, pipe.smdo
        model, n = e.model, p.n
        self.plant = p
        self.R = np.zeros((tick.ROWS, 1, n))
        self.t = np.zeros(1)
        R = self.R
        q, qd = R[tick.Q], R[tick.QD]  # one object each: q_m is q (perfect sensors)
        self.chunk = RemoteChunk(t=self.t, q=q, qd=qd, tau=R[tick.TAU], q_ref=R[tick.Q_REF],
                                 w=R[tick.W], eta_hat=R[tick.ETA_HAT], tau_hat=R[tick.TAU_HAT],
                                 qd_hat=R[tick.QD_HAT], q_m=q, qd_m=qd)
        self.payload = np.zeros(4 + 4 * n) if payload is None else payload
        self.ref = np.zeros(2 * n)  # (q_r, qd_r), for step_one
        self.no_truth = np.zeros((1, 1))
        d = p.data
        addrs = [p._step_addr, p.model._address, d._address, d.qpos.ctypes.data,
                 d.qvel.ctypes.data, d.ctrl.ctypes.data]
        S = np.array([e.k, float(e.k_scaled), e.dt, p.dt])
        X = np.zeros((n + 3, n))
        head = (p.pd.kp, p.pd.kd, e.lam, S, e.qd_hat, e.eta_hat)
        if isinstance(model, TwoLinkModel):
            self.kernel = tick.tick_twolink
            A = np.array(addrs + [0, 0], dtype=np.int64)
            args = (A, *head, model.params, tick.twolink_mass_constants(model))
        else:
            # the stages and mj_fullM of MujocoModel.mass_matrix_batch
            names = MASS_STAGES if model.evaluation == "minimal" else ("mj_fwdPosition",)
            stages = [address(s) for s in names]
            A = np.array(addrs + [address("mj_fullM"), len(stages), *stages], dtype=np.int64)
            self.kernel = tick.tick_mujoco
            args = (A, *head, model._kernel_params, model.v0 is not None)
        self.args = (*args, p._wblock, R, self.t, X, self.payload)

    def run(self, ref: np.ndarray, t_tick: float, echo_t1: float, echo_t2: float,
            cmd_seq: float, truth: np.ndarray, row: int) -> None:
        """One step under ``ref`` = (q_r, qd_r) (2 n,); the payload's scalars are
        ``t_tick``, ``echo_t1``, ``echo_t2`` and ``cmd_seq`` (all float); with
        ``row >= 0`` the truth row goes to ``truth[row]``."""
        p = self.plant
        w = p._wpos
        if w >= W_ROWS:
            p.refill_disturbance()
            w = 0
        self.kernel(*self.args, truth, ref, p.k, w, t_tick, echo_t1, echo_t2, cmd_seq, row)
        p.k += 1
        p._wpos = w + 1
