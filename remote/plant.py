"""The remote robot: MuJoCo under a zero-order-hold PD law with a random disturbance.

The plant is a stage: :meth:`Plant.step` advances ``n`` steps and returns a
:class:`PlantChunk` of the samples it produced, so a live run (many small
chunks) and a batch run (one chunk) follow the same code and give the same
numbers bit for bit.

Sample ``i`` of a chunk holds the state at ``t_i`` and the torque applied over
``[t_i, t_i + dt)``: the controller reads the state, computes
``tau = kp (q_r - q) + kd (qd_r - qd) + w`` (:class:`~telerecon.remote.pd.PDLaw`)
and holds it for the whole RK4 step, as a digital controller would.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from telerecon.jit import njit
from telerecon.remote.pd import PDLaw, pd_torque
from telerecon.remote.reference import Reference
from telerecon.remote.sensor import Measured, Sensors, _sense, perfect
from telerecon.robot.mjc import address, call2
from telerecon.robot.mjcf import compile_model, load_spec

# The plant loop runs compiled and calls MuJoCo's own mj_step through its C
# address (robot.mjc), so a step costs what MuJoCo costs and not a Python round
# trip.  Where the library cannot be found the same loop runs in Python through
# the bindings, with identical results.


#: steps of disturbance the one-step path draws at once (Plant.step_one)
W_BLOCK = 256


@njit(cache=True, nogil=True)  # the plant runs beside the observers (engine.run_cases)
def _pd_loop(step, m_addr, d_addr, qpos, qvel, ctrl, q_ref, qd_ref, w, kp, kd,
             q, qd, tau):  # pragma: no cover - compiled
    n = qpos.shape[0]
    for i in range(q.shape[0]):
        for j in range(n):
            q[i, j] = qpos[j]
            qd[i, j] = qvel[j]
            tau[i, j] = pd_torque(kp[j], kd[j], q_ref[i, j], qpos[j], qd_ref[i, j],
                                  qvel[j]) + w[i, j]
            ctrl[j] = tau[i, j]
        call2(step, m_addr, d_addr)


@njit(cache=True, nogil=True)
def _pd_sensed_loop(step, m_addr, d_addr, qpos, qvel, ctrl, q_ref, qd_ref, w, kp, kd,
                    q, qd, tau, noise, res, mode, a, dt, last, vel, first, q_m, qd_m
                    ):  # pragma: no cover - compiled
    """:func:`_pd_loop` on what the sensors measure (:mod:`telerecon.remote.sensor`): the
    PD law reads q_m, qd_m; q, qd keep the true state."""
    n = qpos.shape[0]
    for i in range(q.shape[0]):
        for j in range(n):
            q[i, j] = qpos[j]
            qd[i, j] = qvel[j]
        _sense(qpos, qvel, noise[i], res, mode, a, dt, last, vel, first[0], q_m[i], qd_m[i])
        first[0] = False
        for j in range(n):
            tau[i, j] = pd_torque(kp[j], kd[j], q_ref[i, j], q_m[i, j], qd_ref[i, j],
                                  qd_m[i, j]) + w[i, j]
            ctrl[j] = tau[i, j]
        call2(step, m_addr, d_addr)


@dataclass
class PlantChunk(Measured):
    """Samples produced by :meth:`Plant.step`; arrays of shape (N,) or (N, n)."""

    t: np.ndarray  #: sample times (s)
    q: np.ndarray  #: joint angles (rad)
    qd: np.ndarray  #: joint velocities (rad/s)
    tau: np.ndarray  #: total input torque held over the step, PD + disturbance (N m)
    q_ref: np.ndarray  #: reference angles (rad)
    w: np.ndarray  #: disturbance part of tau (N m)
    #: the measured angles and velocities the PD law used (rad, rad/s): ``q`` and ``qd``
    #: themselves (the same arrays) with perfect sensors
    q_m: np.ndarray | None = None
    qd_m: np.ndarray | None = None


class Plant:
    """MuJoCo simulation of the remote arm under PD control.

    Parameters
    ----------
    mjcf : str
        Bundled asset name or path of the robot's MJCF.
    dt : float
        Step (s); the MJCF's integrator (RK4 for the bundled arm) is kept.
    gravity : float
        g along -z (m/s^2).
    q0, qd0 : array_like
        Initial state (rad, rad/s).
    kp, kd : float or sequence of float
        PD gains, one value or one per joint (N m/rad, N m s/rad); the plant's
        law is :attr:`pd`, a :class:`~telerecon.remote.pd.PDLaw`.
    reference : Reference
        Reference trajectory.
    disturbance : float
        Half-width of the uniform disturbance torque (N m).
    rng : numpy.random.Generator
        Source of the disturbance; injected, never global.
    sensors : Sensors, optional
        What the PD law reads (:mod:`telerecon.remote.sensor`); None, or perfect
        sensors, is the true state.
    """

    def __init__(self, mjcf: str, dt: float, gravity: float, q0, qd0, kp: float, kd: float,
                 reference: Reference, disturbance: float,
                 rng: np.random.Generator, compiled: bool = True,
                 sensors: Sensors | None = None) -> None:
        self.model = compile_model(load_spec(mjcf), gravity, dt)
        self._step_addr = address("mj_step") if compiled else None
        self.data = mujoco.MjData(self.model)
        self.n = self.model.nv
        if self.model.nu != self.n:
            raise ValueError(f"{mjcf}: expected one motor per joint, got nu={self.model.nu}, "
                             f"nv={self.n}")
        if len(q0) != self.model.nq or len(qd0) != self.n:
            raise ValueError(f"sim.q0 and sim.qd0 have {len(q0)} entries; {mjcf} has "
                             f"{self.model.nq} joints")
        nref = reference(np.zeros(1))[0].shape[1]
        if nref != self.n:
            raise ValueError(f"the reference commands {nref} joints; {mjcf} has {self.n} "
                             "(use reference.kind = 'sines' with one entry per joint)")
        self.data.qpos[:] = q0
        self.data.qvel[:] = qd0
        self.dt = dt
        self.pd = PDLaw(kp, kd, self.n)
        self.reference = reference
        self.disturbance = disturbance
        self.rng = rng
        self.sensors = None if sensors is None or perfect(sensors.model) else sensors
        self.k = 0  # index of the next sample
        # disturbance drawn ahead for the one-step paths, refilled in place (the fused tick
        # holds this array); all W_BLOCK rows used up until the first one-step call
        self._wblock = np.zeros((W_BLOCK, self.n))
        self._wpos = W_BLOCK

    def step(self, n: int, reference: tuple[np.ndarray, np.ndarray] | None = None
             ) -> PlantChunk:
        """Advance ``n`` steps; return the ``n`` samples (state before each step).

        ``reference``, (q_r, qd_r) of shape (n, nj), is what the remote has
        received over these steps; by default the plant's own reference.
        """
        m, d = self.model, self.data
        t = (self.k + np.arange(n)) * self.dt
        q_ref, qd_ref = self.reference(t) if reference is None else reference
        q_ref = np.ascontiguousarray(q_ref, dtype=float)
        qd_ref = np.ascontiguousarray(qd_ref, dtype=float)
        # One uniform draw per joint per step, in step order, so the stream does
        # not depend on how the run is chunked.
        w = self._disturbance(n)
        q = np.empty((n, self.n))
        qd = np.empty((n, self.n))
        tau = np.empty((n, self.n))
        pd = self.pd
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        if self.sensors is not None:
            return self._step_sensed(n, t, q_ref, qd_ref, w, q, qd, tau)
        if self._step_addr is not None:
            _pd_loop(self._step_addr, m._address, d._address, qpos, qvel, ctrl, q_ref, qd_ref, w,
                     pd.kp, pd.kd, q, qd, tau)
        else:
            for i in range(n):
                q[i] = qpos
                qd[i] = qvel
                tau[i] = pd.torque(q_ref[i], qpos, qd_ref[i], qvel) + w[i]
                ctrl[:] = tau[i]
                mujoco.mj_step(m, d)
        self.k += n
        return PlantChunk(t=t, q=q, qd=qd, tau=tau, q_ref=q_ref, w=w)

    def _disturbance(self, n: int) -> np.ndarray:
        """The next ``n`` steps' disturbance (n, joints): the draws :meth:`step_one` took
        ahead first, then new ones."""
        left = len(self._wblock) - self._wpos
        if left <= 0:
            return self.rng.uniform(-self.disturbance, self.disturbance, size=(n, self.n))
        take = min(left, n)
        head = self._wblock[self._wpos:self._wpos + take]
        self._wpos += take
        if take == n:
            return head.copy()
        tail = self.rng.uniform(-self.disturbance, self.disturbance, size=(n - take, self.n))
        return np.concatenate([head, tail])

    def buffers(self) -> PlantChunk:
        """The one-row arrays :meth:`step_one` writes into (perfect sensors: q_m is q)."""
        n = self.n
        q, qd = np.zeros((1, n)), np.zeros((1, n))
        self._one_args = (self._step_addr, self.model._address, self.data._address,
                          self.data.qpos, self.data.qvel, self.data.ctrl)
        self._qd_ref = np.zeros((1, n))
        return PlantChunk(t=np.zeros(1), q=q, qd=qd, tau=np.zeros((1, n)),
                          q_ref=np.zeros((1, n)), w=np.zeros((1, n)), q_m=q, qd_m=qd)

    def step_one(self, q_r: np.ndarray, qd_r: np.ndarray, out: PlantChunk) -> PlantChunk:
        """:meth:`step` of one step under the reference ``q_r``, ``qd_r`` (n,), into
        :meth:`buffers`' arrays: nothing allocated, the same numbers (the same draws of
        the disturbance stream, the same compiled loop).  Perfect sensors and the
        compiled loop only (:attr:`one_tick`)."""
        out.t[0] = self.k * self.dt
        out.q_ref[0] = q_r
        qd_ref = self._qd_ref
        qd_ref[0] = qd_r
        if self._wpos >= len(self._wblock):
            self.refill_disturbance()
        out.w[0] = self._wblock[self._wpos]
        self._wpos += 1
        pd = self.pd
        _pd_loop(*self._one_args, out.q_ref, qd_ref, out.w, pd.kp, pd.kd, out.q, out.qd, out.tau)
        self.k += 1
        return out

    def refill_disturbance(self) -> None:
        """The next W_BLOCK steps' draws at once, into the same array, the same stream in
        the same order: Generator.uniform(low, high) is low + (high - low) * next_double."""
        lo = -self.disturbance
        self._wblock[:] = lo + (self.disturbance - lo) * self.rng.random((W_BLOCK, self.n))
        self._wpos = 0

    @property
    def one_tick(self) -> bool:
        """Whether :meth:`step_one` can run (the compiled loop, perfect sensors)."""
        return self._step_addr is not None and self.sensors is None

    def _step_sensed(self, n, t, q_ref, qd_ref, w, q, qd, tau) -> PlantChunk:
        """:meth:`step` with the PD law on the sensors' readings (their own loop, so perfect
        sensing keeps the plain one and its numbers)."""
        m, d, s, pd = self.model, self.data, self.sensors, self.pd
        noise = s.noise(n)
        q_m = np.empty((n, self.n))
        qd_m = np.empty((n, self.n))
        res = float(s.model.resolution)
        args = (noise, res, s.mode, s.a, s.dt, s.last, s.vel, s.first, q_m, qd_m)
        if self._step_addr is not None:
            _pd_sensed_loop(self._step_addr, m._address, d._address, d.qpos, d.qvel, d.ctrl,
                            q_ref, qd_ref, w, pd.kp, pd.kd, q, qd, tau, *args)
        else:
            sense = _sense.py_func
            for i in range(n):
                q[i] = d.qpos
                qd[i] = d.qvel
                sense(d.qpos, d.qvel, noise[i], res, s.mode, s.a, s.dt, s.last, s.vel,
                      bool(s.first[0]), q_m[i], qd_m[i])
                s.first[0] = False
                tau[i] = pd.torque(q_ref[i], q_m[i], qd_ref[i], qd_m[i]) + w[i]
                d.ctrl[:] = tau[i]
                mujoco.mj_step(m, d)
        self.k += n
        return PlantChunk(t=t, q=q, qd=qd, tau=tau, q_ref=q_ref, w=w, q_m=q_m, qd_m=qd_m)
