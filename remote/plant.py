"""The remote robot: MuJoCo under a zero-order-hold PD law with a random disturbance.

The plant is a stage: :meth:`Plant.step` advances ``n`` steps and returns a
:class:`PlantChunk` of the samples it produced, so a live run (many small
chunks) and a batch run (one chunk) follow the same code and give the same
numbers bit for bit.

Sample ``i`` of a chunk holds the state at ``t_i`` and the torque applied over
``[t_i, t_i + dt)``: the controller reads the state, computes
``tau = kp (q_r - q) + kd (qd_r - qd) + w`` and holds it for the whole RK4 step,
as a digital controller would.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numba import njit

from robot.dynamics import per_joint
from robot.mjc import address, call2
from robot.mjcf import compile_model, load_spec

# The plant loop runs compiled and calls MuJoCo's own mj_step through its C
# address (robot.mjc), so a step costs what MuJoCo costs and not a Python round
# trip.  Where the library cannot be found the same loop runs in Python through
# the bindings, with identical results.


@njit(cache=True)
def _pd_loop(step, m_addr, d_addr, qpos, qvel, ctrl, q_ref, qd_ref, w, kp, kd,
             q, qd, tau):  # pragma: no cover - compiled
    n = qpos.shape[0]
    for i in range(q.shape[0]):
        for j in range(n):
            q[i, j] = qpos[j]
            qd[i, j] = qvel[j]
            tau[i, j] = (kp[j] * (q_ref[i, j] - qpos[j]) + kd[j] * (qd_ref[i, j] - qvel[j])
                         + w[i, j])
            ctrl[j] = tau[i, j]
        call2(step, m_addr, d_addr)


@dataclass(frozen=True)
class PaperReference:
    """The paper's reference trajectory (Section 4).

    ``q_ra = rate * t`` for ``t <= ramp_end`` and held after;
    ``q_rb = amplitude_b * sin(omega_b * t)``.  Angles in rad, t in s.
    """

    ramp_rate: float = 0.02
    ramp_end: float = 60.0
    amplitude_b: float = 0.5
    omega_b: float = 0.2

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_r, qd_r)`` at times ``t`` (shape (N,)), each of shape (N, 2)."""
        t = np.asarray(t, dtype=float)
        ramp = t <= self.ramp_end
        q = np.empty((len(t), 2))
        qd = np.empty((len(t), 2))
        q[:, 0] = np.where(ramp, self.ramp_rate * t, self.ramp_rate * self.ramp_end)
        qd[:, 0] = np.where(ramp, self.ramp_rate, 0.0)
        q[:, 1] = self.amplitude_b * np.sin(self.omega_b * t)
        qd[:, 1] = self.amplitude_b * self.omega_b * np.cos(self.omega_b * t)
        return q, qd


@dataclass(frozen=True)
class SinesReference:
    """q_rj = offset_j + amplitude_j sin(omega_j t + phase_j), for any number of joints."""

    offset: tuple[float, ...]
    amplitude: tuple[float, ...]
    omega: tuple[float, ...]
    phase: tuple[float, ...]

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)[:, None]
        a, w, ph = (np.asarray(v, dtype=float) for v in (self.amplitude, self.omega, self.phase))
        arg = w * t + ph
        return np.asarray(self.offset) + a * np.sin(arg), a * w * np.cos(arg)


@dataclass(frozen=True)
class LaggedReference:
    """A reference seen ``lag`` seconds late, held at its start before t = lag.

    What the remote follows when commands cross a delayed forward link, and
    what the local side models it as following.
    """

    reference: PaperReference
    lag: float

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.reference(np.maximum(np.asarray(t, dtype=float) - self.lag, 0.0))


@dataclass
class PlantChunk:
    """Samples produced by :meth:`Plant.step`; arrays of shape (N,) or (N, n)."""

    t: np.ndarray  #: sample times (s)
    q: np.ndarray  #: joint angles (rad)
    qd: np.ndarray  #: joint velocities (rad/s)
    tau: np.ndarray  #: total input torque held over the step, PD + disturbance (N m)
    q_ref: np.ndarray  #: reference angles (rad)
    w: np.ndarray  #: disturbance part of tau (N m)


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
    kp, kd : float
        PD gains (N m/rad, N m s/rad).
    reference : PaperReference
        Reference trajectory.
    disturbance : float
        Half-width of the uniform disturbance torque (N m).
    rng : numpy.random.Generator
        Source of the disturbance; injected, never global.
    """

    def __init__(self, mjcf: str, dt: float, gravity: float, q0, qd0, kp: float, kd: float,
                 reference: PaperReference, disturbance: float,
                 rng: np.random.Generator, compiled: bool = True) -> None:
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
        self.kp = per_joint(kp, self.n, "controller.kp")
        self.kd = per_joint(kd, self.n, "controller.kd")
        self.reference = reference
        self.disturbance = disturbance
        self.rng = rng
        self.k = 0  # index of the next sample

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
        w = self.rng.uniform(-self.disturbance, self.disturbance, size=(n, self.n))
        q = np.empty((n, self.n))
        qd = np.empty((n, self.n))
        tau = np.empty((n, self.n))
        kp, kd = self.kp, self.kd
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        if self._step_addr is not None:
            _pd_loop(self._step_addr, m._address, d._address, qpos, qvel, ctrl, q_ref, qd_ref, w,
                     kp, kd, q, qd, tau)
        else:
            for i in range(n):
                q[i] = qpos
                qd[i] = qvel
                tau[i] = kp * (q_ref[i] - qpos) + kd * (qd_ref[i] - qvel) + w[i]
                ctrl[:] = tau[i]
                mujoco.mj_step(m, d)
        self.k += n
        return PlantChunk(t=t, q=q, qd=qd, tau=tau, q_ref=q_ref, w=w)
