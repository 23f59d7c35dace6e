"""Rigid-body dynamics behind one small interface.

Every observer in telerecon needs the same three things of a robot model:
the inertia matrix ``M(q)``, the bias force ``b(q, qd) = C(q, qd) qd + G(q)``,
and the forward dynamics ``qdd = M(q)^-1 (u - b(q, qd))``.  Two
implementations exist and the observers never know which one they hold:

* :class:`TwoLinkModel`: the paper's analytic point-mass arm (Section 4),
  compiled with numba; the fast path.
* :class:`MujocoModel`: computed by MuJoCo from any MJCF (``mj_fullM`` for M,
  ``qfrc_bias`` for C qd + G), through only the stages of ``mj_forward`` that
  give those two (see :data:`MINIMAL_STAGES`).

Hot loops call :attr:`Dynamics.accel_kernel`, a function
``accel(q, qd, u, params, out)`` that writes ``qdd`` into ``out``.  For both
models it is a numba function, so the observer loops compile (the MuJoCo one
calls MuJoCo's C API by address, :mod:`telerecon.robot.mjc`); where MuJoCo's
library cannot be found it is a plain Python callable and the same loop source
runs interpreted (slower, identical arithmetic path through the observer).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

import mujoco
import numpy as np
from numba import carray

from telerecon.jit import njit
from telerecon.robot.mjc import address, call2, call3, f64_pointer


def per_joint(value, n: int, name: str = "gain") -> np.ndarray:
    """A gain for each of ``n`` joints, from one value or a list of ``n``."""
    v = np.atleast_1d(np.asarray(value, dtype=float))
    if v.size == 1:
        return np.full(n, float(v[0]))
    if v.size != n:
        raise ValueError(f"{name} has {v.size} values for {n} joints")
    return v


AccelFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


class Dynamics(ABC):
    """Euler-Lagrange model ``M(q) qdd + C(q, qd) qd + G(q) = u``.

    Units: q in rad, qd in rad/s, u in N m, M in kg m^2.
    """

    #: number of joints
    n: int

    @abstractmethod
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Inertia matrix ``M(q)``, shape (n, n)."""

    @abstractmethod
    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Bias force ``C(q, qd) qd + G(q)``, shape (n,)."""

    @property
    @abstractmethod
    def accel_kernel(self) -> tuple[AccelFn, np.ndarray]:
        """``(accel, params)``: ``accel(q, qd, u, params, out)`` writes M^-1 (u - b)."""

    @property
    def compiled(self) -> bool:
        """True when :attr:`accel_kernel` is a numba function (loops can compile)."""
        return False

    def clone(self) -> Dynamics:
        """A copy safe to step from another thread (stateless models return themselves)."""
        return self

    def accel(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """Forward dynamics ``M(q)^-1 (u - C(q, qd) qd - G(q))``, shape (n,)."""
        fn, params = self.accel_kernel
        out = np.empty(self.n)
        u = np.zeros(self.n) if u is None else np.asarray(u, dtype=float)
        fn(np.asarray(q, float), np.asarray(qd, float), u, params, out)
        return out

    # Batch forms over a chunk of samples, shape (N, n).  Defaults loop; the
    # analytic model overrides them with compiled loops.
    def mass_matrix_batch(self, q: np.ndarray) -> np.ndarray:
        """``M(q_i)`` for each row of ``q``, shape (N, n, n)."""
        out = np.empty((len(q), self.n, self.n))
        for i, qi in enumerate(q):
            out[i] = self.mass_matrix(qi)
        return out

    def accel_batch(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Forward dynamics for each row, shape (N, n)."""
        fn, params = self.accel_kernel
        out = np.empty_like(q, dtype=float)
        for i in range(len(q)):
            fn(q[i], qd[i], u[i], params, out[i])
        return out

    # The same into arrays the caller owns (C-contiguous float64): the live remote's tick.
    # Each is the batch form's own computation, so the numbers are the same bit for bit.
    def mass_matrix_batch_into(self, q: np.ndarray, out: np.ndarray) -> None:
        """:meth:`mass_matrix_batch` written into ``out`` (N, n, n)."""
        out[:] = self.mass_matrix_batch(q)

    def accel_batch_into(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray,
                         out: np.ndarray) -> None:
        """:meth:`accel_batch` written into ``out`` (N, n)."""
        out[:] = self.accel_batch(q, qd, u)


# --------------------------------------------------------------------------
# analytic two-link arm


# error_model="numpy": no zero-division check on the determinant (M is positive
# definite); the check is a branch per call and changes no result.
@njit(cache=True, error_model="numpy", inline="always")
def twolink_base(q, qd, u, p0, p1, p2, p3, p4, out):  # pragma: no cover - compiled
    """qdd = M^-1 (u - C qd - G) of the two-link arm from its five base parameters.

    M, C and G are linear in (p0 ... p4) = ((m_a + m_b) l_a^2, m_b l_b^2, m_b l_a l_b,
    (m_a + m_b) g l_a, m_b g l_b) (kg m^2, kg m^2, kg m^2, N m, N m): the one body of
    both the nominal arm (:func:`_twolink`) and the identified one
    (``robot.regressor.base_accel``).
    """
    cb = np.cos(q[1])
    h = p2 * np.sin(q[1])
    m11 = p0 + p1 + 2.0 * p2 * cb
    m12 = p1 + p2 * cb
    m22 = p1
    s_ab = np.sin(q[0] + q[1])
    # C qd with C11 = -h qd_b, C12 = -h (qd_a + qd_b), C21 = h qd_a, C22 = 0
    b1 = -h * qd[1] * qd[0] - h * (qd[0] + qd[1]) * qd[1]
    b1 += p3 * np.sin(q[0]) + p4 * s_ab
    b2 = h * qd[0] * qd[0] + p4 * s_ab
    r1 = u[0] - b1
    r2 = u[1] - b2
    det = m11 * m22 - m12 * m12
    out[0] = (m22 * r1 - m12 * r2) / det
    out[1] = (m11 * r2 - m12 * r1) / det


@njit(cache=True, error_model="numpy", inline="always")
def _twolink(q, qd, u, p, o, out):  # pragma: no cover - compiled
    """qdd = M^-1 (u - C qd - G) for the point-mass arm; p[o:o+5] = (m_a, m_b, l_a, l_b, g).

    The base parameters are formed in the order this function always used (2 m_b l_a
    l_b cb = 2 (m_b l_a l_b) cb exactly), so its numbers are the same bit for bit.
    """
    ma, mb, la, lb, g = p[o], p[o + 1], p[o + 2], p[o + 3], p[o + 4]
    twolink_base(q, qd, u, (ma + mb) * la * la, mb * lb * lb, mb * la * lb,
                 (ma + mb) * g * la, mb * g * lb, out)


@njit(cache=True, error_model="numpy")
def twolink_accel(q, qd, u, p, out):  # pragma: no cover - compiled
    """qdd = M^-1 (u - C qd - G) for the point-mass two-link arm; p = (m_a, m_b, l_a, l_b, g)."""
    _twolink(q, qd, u, p, 0, out)


@njit(cache=True)
def _twolink_accel_batch(q, qd, u, p, out):  # pragma: no cover - compiled
    for i in range(q.shape[0]):
        twolink_accel(q[i], qd[i], u[i], p, out[i])


# MuJoCo's forward dynamics from compiled code.  The model is data: p holds
# addresses (exact in float64, which holds integers up to 2^53) after a leading
# tag: the mjModel, the mjData, its qpos, qvel and qfrc_applied buffers, the
# buffer the result is read from, then the MuJoCo stages to call, in order
# (ACCEL_STAGES0 onwards, their count at ACCEL_NSTAGES).  Passing functions or
# pointers as objects instead would defeat numba's disk cache.
MUJOCO = 1.0
ACCEL_NSTAGES, ACCEL_STAGES0 = 7, 8

#: the stages of ``mj_forward`` that M^-1 (u - b) depends on, for a model without
#: constraints, tendons or actuator forces at zero control (:func:`minimal_blocker`):
#: kinematics and com frames, M and its factor, then the velocity stage
#: (``qfrc_bias`` by RNE, passive forces) and ``mj_fwdAcceleration``, which forms
#: qacc_smooth = M^-1 (passive - bias + applied) exactly as ``mj_forward`` does.
#: Left out: collision, constraints, islands, transmission, actuation, sensors,
#: energy; ``mj_forward`` then copies qacc_smooth to qacc unchanged (no constraint).
MINIMAL_STAGES = ("mj_kinematics", "mj_comPos", "mj_makeM", "mj_factorM", "mj_fwdVelocity",
                  "mj_fwdAcceleration")
#: the stages M alone needs (the SMDO's batch of mass matrices)
MASS_STAGES = ("mj_kinematics", "mj_comPos", "mj_makeM")
#: how :class:`MujocoModel` evaluates the dynamics
EVALUATIONS = ("auto", "minimal", "forward")


@njit(cache=True, inline="always")
def _accel_buffers(p, n):  # pragma: no cover - compiled
    """The model, the data and the qpos, qvel, qfrc_applied and qacc views p points to."""
    return (np.intp(p[1]), np.intp(p[2]), carray(f64_pointer(np.intp(p[3])), n),
            carray(f64_pointer(np.intp(p[4])), n), carray(f64_pointer(np.intp(p[5])), n),
            carray(f64_pointer(np.intp(p[6])), n))


@njit(cache=True, inline="always")
def _accel_stages(p, m, d, acc, out):  # pragma: no cover - compiled
    """Run the stages p lists and read the acceleration into ``out``."""
    for k in range(int(p[ACCEL_NSTAGES])):
        call2(np.intp(p[ACCEL_STAGES0 + k]), m, d)
    for j in range(out.shape[0]):
        out[j] = acc[j]


@njit(cache=True)
def mujoco_accel(q, qd, u, p, out):  # pragma: no cover - compiled
    """MuJoCo's acceleration with u as the applied generalised force, stages as p lists them."""
    n = q.shape[0]
    m, d, qpos, qvel, frc, acc = _accel_buffers(p, n)
    for j in range(n):
        qpos[j] = q[j]
        qvel[j] = qd[j]
        frc[j] = u[j]
    _accel_stages(p, m, d, acc, out)


@njit(cache=True)
def _accel_batch(q, qd, u, p, out):  # pragma: no cover - compiled
    for i in range(q.shape[0]):
        mujoco_accel(q[i], qd[i], u[i], p, out[i])


@njit(cache=True)
def mujoco_friction_accel(q, qd, u, p, out):  # pragma: no cover - compiled
    """:func:`mujoco_accel` with each joint's viscous and Coulomb friction taken from u:
    u_j - b_j qd_j - f_j tanh(qd_j / V0), with V0, then b, then f (n each) after the
    stages in p (:class:`MujocoModel` ``friction``).  A smooth sign: MuJoCo's own
    frictionloss is a constraint, which its minimal stages (and RK4 at the twin's
    step, without the solver) do not have."""
    n = q.shape[0]
    m, d, qpos, qvel, frc, acc = _accel_buffers(p, n)
    k = ACCEL_STAGES0 + int(p[ACCEL_NSTAGES])
    v0 = p[k]
    for j in range(n):
        qpos[j] = q[j]
        qvel[j] = qd[j]
        frc[j] = u[j] - p[k + 1 + j] * qd[j] - p[k + 1 + n + j] * np.tanh(qd[j] / v0)
    _accel_stages(p, m, d, acc, out)


@njit(cache=True)
def _friction_accel_batch(q, qd, u, p, out):  # pragma: no cover - compiled
    for i in range(q.shape[0]):
        mujoco_friction_accel(q[i], qd[i], u[i], p, out[i])


class TwoLinkModel(Dynamics):
    """The paper's analytic two-link arm (point masses at the link tips).

    Parameters
    ----------
    m_a, m_b : float
        Tip masses of links a and b (kg).
    l_a, l_b : float
        Link lengths (m).
    g : float
        Gravity acting in the arm's plane (m/s^2); 0 is the same arm in a
        horizontal plane.
    """

    n = 2

    def __init__(self, m_a: float, m_b: float, l_a: float, l_b: float, g: float) -> None:
        self.params = np.array([m_a, m_b, l_a, l_b, g], dtype=float)

    def __repr__(self) -> str:
        m_a, m_b, l_a, l_b, g = self.params
        return f"TwoLinkModel(m_a={m_a}, m_b={m_b}, l_a={l_a}, l_b={l_b}, g={g})"

    @property
    def compiled(self) -> bool:
        return True

    @property
    def accel_kernel(self) -> tuple[AccelFn, np.ndarray]:
        return twolink_accel, self.params

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        return self.mass_matrix_batch(np.asarray(q, float)[None])[0]

    def mass_matrix_batch(self, q: np.ndarray) -> np.ndarray:
        m_a, m_b, l_a, l_b, _ = self.params
        cb = np.cos(np.asarray(q, float)[:, 1])
        out = np.empty((len(cb), 2, 2))
        out[:, 0, 0] = (m_a + m_b) * l_a**2 + m_b * l_b**2 + 2 * m_b * l_a * l_b * cb
        out[:, 0, 1] = out[:, 1, 0] = m_b * l_b**2 + m_b * l_a * l_b * cb
        out[:, 1, 1] = m_b * l_b**2
        return out

    def mass_matrix_batch_into(self, q: np.ndarray, out: np.ndarray) -> None:
        if len(q) != 1:
            out[:] = self.mass_matrix_batch(q)
            return
        # one row: numpy's cos (the batch form's), the rest the same float operations
        m_a, m_b, l_a, l_b, _ = self.params
        cb = float(np.cos(q[:, 1])[0])
        out[0, 0, 0] = (m_a + m_b) * l_a**2 + m_b * l_b**2 + 2 * m_b * l_a * l_b * cb
        out[0, 0, 1] = out[0, 1, 0] = m_b * l_b**2 + m_b * l_a * l_b * cb
        out[0, 1, 1] = m_b * l_b**2

    def accel_batch_into(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray,
                         out: np.ndarray) -> None:
        _twolink_accel_batch(q, qd, u, self.params, out)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        m_a, m_b, l_a, l_b, g = self.params
        qa, qb = q
        va, vb = qd
        h = m_b * l_a * l_b * np.sin(qb)
        s_ab = np.sin(qa + qb)
        return np.array(
            [
                -h * vb * va - h * (va + vb) * vb + (m_a + m_b) * g * l_a * np.sin(qa)
                + m_b * g * l_b * s_ab,
                h * va * va + m_b * g * l_b * s_ab,
            ]
        )

    def accel_batch(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.empty((len(q), 2))
        _twolink_accel_batch(
            np.ascontiguousarray(q, float), np.ascontiguousarray(qd, float),
            np.ascontiguousarray(u, float), self.params, out,
        )
        return out


# --------------------------------------------------------------------------
# MuJoCo-computed model


@njit(cache=True)
def _mj_mass_batch(stages, full_m, m_addr, d_addr, qpos, q, out):  # pragma: no cover
    """M(q_i) for each row: the position stages listed, then mj_fullM into out[i]."""
    nv = out.shape[1]
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            qpos[j] = q[i, j]
        for k in range(stages.shape[0]):
            call2(stages[k], m_addr, d_addr)
        call3(full_m, m_addr, d_addr, out.ctypes.data + i * nv * nv * 8)


def minimal_blocker(model: mujoco.MjModel) -> str | None:
    """What could make ``mj_forward``'s qacc differ from :data:`MINIMAL_STAGES`' (None: nothing).

    The minimal stages skip constraints, tendons and actuation.  That gives
    MuJoCo's own qacc bit for bit when no constraint can be active (no
    contact, limit, friction loss or equality), no tendon or flex adds to M
    or the bias, and every actuator's force is zero at zero control (the
    observers apply u through ``qfrc_applied``).  Decided once from the model.
    """
    D, E = mujoco.mjtDisableBit, mujoco.mjtEnableBit

    def off(bit) -> bool:
        return bool(model.opt.disableflags & bit)

    if model.ntendon or model.nflex:
        return "tendons or flexes"
    if model.nplugin or model.opt.enableflags & E.mjENBL_SLEEP:
        return "plugins or sleeping"
    if not off(D.mjDSBL_CONSTRAINT):
        if model.neq and not off(D.mjDSBL_EQUALITY):
            return "equality constraints"
        if not off(D.mjDSBL_CONTACT) and (model.npair or (
                model.geom_contype.any() and model.geom_conaffinity.any())):
            return "contacts"
        if not off(D.mjDSBL_LIMIT) and model.jnt_limited.any():
            return "joint limits"
        if not off(D.mjDSBL_FRICTIONLOSS) and (model.dof_frictionloss > 0).any():
            return "friction loss"
    if model.nu and not off(D.mjDSBL_ACTUATION) and (
            model.actuator_biastype.any() or model.actuator_dyntype.any()
            or model.actuator_gaintype.any() or model.jnt_actgravcomp.any()):
        return "actuators with a bias, a state or a gain that is not fixed"
    return None


class MujocoModel(Dynamics):
    """Dynamics computed by MuJoCo from a compiled ``MjModel``.

    ``M`` comes from ``mj_fullM`` and ``C qd + G`` from ``qfrc_bias``, so any
    MJCF with hinge or slide joints works.  The model owns a private
    ``MjData``; it never touches the plant's.  Controls are held at zero and
    the generalized force ``u`` enters through ``qfrc_applied``, so the
    acceleration is exactly ``M^-1 (u - b)`` as long as the model has no
    passive forces or constraints (the arm has none).

    Parameters
    ----------
    model : mujoco.MjModel
        The compiled model (nq == nv).
    evaluation : {"auto", "minimal", "forward"}
        How the compiled accel evaluates the dynamics.  ``"minimal"``: only
        :data:`MINIMAL_STAGES` (about 0.6 of ``mj_forward``'s cost at n = 7),
        which gives ``mj_forward``'s qacc bit for bit on a model that
        :func:`minimal_blocker` passes (``ValueError`` otherwise).
        ``"forward"``: the full ``mj_forward`` per evaluation.  ``"auto"``
        (default): minimal where the model allows it, else forward.
    friction : float or None
        With a V0 (rad/s or m/s), each joint also has a viscous friction b and a
        Coulomb friction f tanh(qd / V0) (:func:`mujoco_friction_accel`), both 0 until
        :meth:`set_friction` (the adaptive twin's identified friction).  None
        (default): none but the model's own passive forces.
    """

    def __init__(self, model: mujoco.MjModel, evaluation: str = "auto",
                 friction: float | None = None) -> None:
        if model.nq != model.nv:
            raise ValueError("only hinge and slide joints are supported (nq == nv)")
        if evaluation not in EVALUATIONS:
            raise ValueError(f"evaluation is one of {', '.join(EVALUATIONS)}, "
                             f"not {evaluation!r}")
        blocker = minimal_blocker(model)
        if evaluation == "minimal" and blocker is not None:
            raise ValueError(f"the minimal evaluation needs a model without {blocker}")
        if evaluation == "auto":
            evaluation = "forward" if blocker is not None else "minimal"
        #: ``"minimal"`` or ``"forward"``: what the compiled accel calls
        self.evaluation = evaluation
        self.model = model
        self.data = mujoco.MjData(model)
        self.n = model.nv
        self._M = np.zeros((self.n, self.n))
        self._mass_args = None  # mass_matrix_batch_into's kernel arguments, once
        minimal = evaluation == "minimal"
        stages = [address(s) for s in (MINIMAL_STAGES if minimal else ("mj_forward",))]
        d = self.data
        # MuJoCo's own buffers, written and read by the compiled accel; the
        # minimal stages leave their result in qacc_smooth (mj_forward copies it to qacc)
        result = d.qacc_smooth if minimal else d.qacc
        self._kernel_params = None if None in stages else np.array(
            [MUJOCO, model._address, d._address, d.qpos.ctypes.data, d.qvel.ctypes.data,
             d.qfrc_applied.ctypes.data, result.ctypes.data, len(stages), *stages],
            dtype=float)
        if self._kernel_params is not None:
            assert all(float(int(v)) == v for v in self._kernel_params)
        #: V0 of the joints' friction, or None (``friction``)
        self.v0 = None if friction is None else float(friction)
        #: each joint's viscous b then Coulomb f (2 n; empty without ``friction``)
        self.joint_friction = np.zeros(0 if friction is None else 2 * self.n)
        if friction is not None and self._kernel_params is not None:
            self._kernel_params = np.r_[self._kernel_params, self.v0, self.joint_friction]

    def set_friction(self, b: np.ndarray, f: np.ndarray) -> None:
        """Each joint's viscous b and Coulomb f from now on (a model made with
        ``friction``); in place, where the compiled loops read them."""
        self.joint_friction[:self.n] = b
        self.joint_friction[self.n:] = f
        if self._kernel_params is not None:
            self._kernel_params[-2 * self.n:] = self.joint_friction

    def _friction_force(self, qd: np.ndarray) -> np.ndarray:
        """b qd + f tanh(qd / V0) (0 without ``friction``)."""
        if self.v0 is None:
            return np.zeros(self.n)
        qd = np.asarray(qd, float)
        b, f = self.joint_friction[:self.n], self.joint_friction[self.n:]
        return b * qd + f * np.tanh(qd / self.v0)

    def clone(self) -> MujocoModel:
        """The same model with its own MjData (one per thread that steps it)."""
        out = MujocoModel(self.model, self.evaluation, self.v0)
        if self.v0 is not None:
            out.set_friction(self.joint_friction[:self.n], self.joint_friction[self.n:])
        return out

    @property
    def compiled(self) -> bool:
        return self._kernel_params is not None

    def __repr__(self) -> str:
        return (f"MujocoModel(nv={self.n}, gravity={self.model.opt.gravity.tolist()}, "
                f"evaluation={self.evaluation!r})")

    def _forward(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray | None = None) -> None:
        d = self.data
        d.qpos[:] = q
        d.qvel[:] = qd
        d.qfrc_applied[:] = 0.0 if u is None else u
        mujoco.mj_forward(self.model, d)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self._forward(q, np.zeros(self.n))
        mujoco.mj_fullM(self.model, self.data, self._M)
        return self._M.copy()

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self._forward(q, qd)
        if self.v0 is not None:
            return self.data.qfrc_bias + self._friction_force(qd)
        return self.data.qfrc_bias.copy()

    def mass_matrix_batch(self, q: np.ndarray) -> np.ndarray:
        names = MASS_STAGES if self.evaluation == "minimal" else ("mj_fwdPosition",)
        stages, full = [address(s) for s in names], address("mj_fullM")
        if None in stages or full is None:
            return super().mass_matrix_batch(q)
        out = np.empty((len(q), self.n, self.n))
        _mj_mass_batch(np.array(stages, dtype=np.intp), full, self.model._address,
                       self.data._address, self.data.qpos, np.ascontiguousarray(q, dtype=float),
                       out)
        return out

    def mass_matrix_batch_into(self, q: np.ndarray, out: np.ndarray) -> None:
        if self._mass_args is None:
            names = MASS_STAGES if self.evaluation == "minimal" else ("mj_fwdPosition",)
            stages, full = [address(s) for s in names], address("mj_fullM")
            self._mass_args = False if None in stages or full is None else (
                np.array(stages, dtype=np.intp), full, self.model._address, self.data._address,
                self.data.qpos)
        if self._mass_args is False:
            out[:] = self.mass_matrix_batch(q)
            return
        _mj_mass_batch(*self._mass_args, q, out)

    def accel_batch_into(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray,
                         out: np.ndarray) -> None:
        if self._kernel_params is None:
            out[:] = self.accel_batch(q, qd, u)
            return
        batch = _accel_batch if self.v0 is None else _friction_accel_batch
        batch(q, qd, u, self._kernel_params, out)

    def _accel(self, q, qd, u, params, out) -> None:
        if self.v0 is not None:
            u = np.asarray(u, float) - self._friction_force(qd)
        self._forward(q, qd, u)
        out[:] = self.data.qacc

    @property
    def accel_kernel(self) -> tuple[AccelFn, np.ndarray]:
        if self._kernel_params is not None:
            fn = mujoco_accel if self.v0 is None else mujoco_friction_accel
            return fn, self._kernel_params
        return self._accel, np.zeros(0)

    def accel_batch(self, q: np.ndarray, qd: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self._kernel_params is None:
            return super().accel_batch(q, qd, u)
        out = np.empty((len(q), self.n))
        batch = _accel_batch if self.v0 is None else _friction_accel_batch
        batch(np.ascontiguousarray(q, float), np.ascontiguousarray(qd, float),
              np.ascontiguousarray(u, float), self._kernel_params, out)
        return out
