"""The analytic two-link arm as linear in its base parameters: ``tau = Y(q, qd, qdd) pi``.

Same conventions as :func:`telerecon.robot.dynamics.twolink_accel` (point masses
m_a, m_b at the tips of links of lengths l_a, l_b, gravity g in the arm's plane,
q_b relative to link a).  With c = cos q_b, s = sin q_b, the five base parameters
are (g known and folded in)::

    pi = ((m_a + m_b) l_a^2,  m_b l_b^2,  m_b l_a l_b,  (m_a + m_b) g l_a,  m_b g l_b)

and the regressor rows (tau_a, tau_b)::

    Y_a = [qdd_a, qdd_a + qdd_b, c (2 qdd_a + qdd_b) - s qd_b qd_a - s (qd_a + qd_b) qd_b,
           sin q_a, sin(q_a + q_b)]
    Y_b = [0,     qdd_a + qdd_b, c qdd_a + s qd_a^2,                                  0,
           sin(q_a + q_b)]

:func:`base_accel` is the forward dynamics in these parameters.  The products
are formed in the order :func:`~telerecon.robot.dynamics.twolink_accel` forms
them (and 2 x is exact), so with ``pi = base_parameters(m_a, ...)`` it gives the
same numbers bit for bit: an adaptive twin whose identification is off is the twin.
"""

from __future__ import annotations

import numpy as np

from telerecon.jit import njit
from telerecon.robot.dynamics import AccelFn, Dynamics, TwoLinkModel, twolink_base

#: number of base parameters of the two-link arm
NPI = 5
#: the joint friction a :class:`TwoLinkBaseModel` may carry after its base parameters:
#: viscous b_a, b_b (N m s/rad), then Coulomb f_a, f_b (N m)
NFR = 4
#: the velocity (rad/s) of the smooth sign tanh(qd / V0) the Coulomb friction is modelled
#: with.  Small against the arm's speeds under the PD law (~0.3-3 rad/s on hard), so the
#: friction is f sign(qd) but within a few V0 of a reversal; large enough that (i) the
#: measured velocity's noise (17-bit encoders, difference velocities filtered at 100 Hz:
#: ~1e-3-1e-2 rad/s on hard_real) does not flip the regression's sign column at rest, and
#: (ii) the twin's RK4 at dt = 1 ms stays far from stiff: the slope f / V0 (at most
#: 0.2 / 0.02 = 10 N m s/rad on two_link_real.xml) over the smallest inertia (m_b l_b^2
#: = 0.125 kg m^2) is ~100/s, |lambda dt| ~ 0.1 against RK4's limit 2.8.  MuJoCo's own
#: frictionloss is smooth too (a soft constraint), over a width of the same order.
V0 = 0.02


def base_parameters(m_a: float, m_b: float, l_a: float, l_b: float, g: float) -> np.ndarray:
    """``pi`` of the arm (kg m^2, kg m^2, kg m^2, N m, N m), in twolink_accel's product order."""
    return np.array([(m_a + m_b) * l_a * l_a, m_b * l_b * l_b, m_b * l_a * l_b,
                     (m_a + m_b) * g * l_a, m_b * g * l_b])


@njit(cache=True, error_model="numpy")
def base_accel(q, qd, u, p, out):  # pragma: no cover - compiled
    """qdd = M^-1 (u - C qd - G) with M, C, G linear in p = pi (five base parameters);
    with nine, the joints' friction too: u - b qd - f tanh(qd / V0), p[5:7] = b,
    p[7:9] = f (five: the torque as it is, the numbers of old bit for bit)."""
    if p.shape[0] > NPI:
        ue = np.empty(2)
        for j in range(2):
            ue[j] = u[j] - p[NPI + j] * qd[j] - p[NPI + 2 + j] * np.tanh(qd[j] / V0)
        twolink_base(q, qd, ue, p[0], p[1], p[2], p[3], p[4], out)
    else:
        twolink_base(q, qd, u, p[0], p[1], p[2], p[3], p[4], out)


@njit(cache=True, inline="always")
def regressor_rows(q0, q1, v0, v1, a0, a1, out):  # pragma: no cover - compiled
    """Y(q, qd, qdd) into ``out`` (2, 5): tau = out @ pi."""
    c = np.cos(q1)
    s = np.sin(q1)
    s01 = np.sin(q0 + q1)
    out[0, 0] = a0
    out[0, 1] = a0 + a1
    out[0, 2] = c * (2.0 * a0 + a1) - s * v1 * v0 - s * (v0 + v1) * v1
    out[0, 3] = np.sin(q0)
    out[0, 4] = s01
    out[1, 0] = 0.0
    out[1, 1] = a0 + a1
    out[1, 2] = c * a0 + s * v0 * v0
    out[1, 3] = 0.0
    out[1, 4] = s01


@njit(cache=True, inline="always")
def momentum_rows(q1, v0, v1, P, W):  # pragma: no cover - compiled
    """The same torque without qdd: tau = d/dt (P pi) + W pi, P pi = M(q) qd the generalised
    momentum and W pi = -Mdot qd + C qd + G = -dL/dq; both need only q and qd (Lagrange)."""
    c = np.cos(q1)
    s = np.sin(q1)
    P[0, 0] = v0
    P[0, 1] = v0 + v1
    P[0, 2] = c * (2.0 * v0 + v1)
    P[1, 0] = 0.0
    P[1, 1] = v0 + v1
    P[1, 2] = c * v0
    for r in range(2):
        P[r, 3] = 0.0
        P[r, 4] = 0.0
        W[r, 0] = 0.0
        W[r, 1] = 0.0
    W[0, 2] = 0.0
    W[1, 2] = s * v0 * (v0 + v1)


def momentum_regressor(q, qd) -> tuple[np.ndarray, np.ndarray]:
    """``(P, W)`` (2, 5) each: ``P @ pi = M(q) qd``, ``W @ pi = tau - d/dt (M(q) qd)``;
    the gravity columns of ``W`` are sin q_a and sin(q_a + q_b)."""
    P = np.empty((2, NPI))
    W = np.empty((2, NPI))
    momentum_rows(float(q[1]), float(qd[0]), float(qd[1]), P, W)
    s01 = np.sin(q[0] + q[1])
    W[0, 3], W[0, 4], W[1, 3], W[1, 4] = np.sin(q[0]), s01, 0.0, s01
    return P, W


def regressor(q, qd, qdd) -> np.ndarray:
    """``Y`` (2, 5) at one state (rad, rad/s, rad/s^2): ``Y @ pi`` is the torque (N m)."""
    out = np.empty((2, NPI))
    regressor_rows(float(q[0]), float(q[1]), float(qd[0]), float(qd[1]), float(qdd[0]),
                   float(qdd[1]), out)
    return out


def is_consistent(pi: np.ndarray, nominal: np.ndarray, margin: float = 1e-3) -> bool:
    """Whether ``pi`` is a point-mass arm's: positive inertias, M(q) positive definite for
    every q (pi_0 pi_1 > pi_2^2, with a relative ``margin``), gravity terms of the
    nominal's sign (zero where gravity is off)."""
    p = np.asarray(pi, float)
    if not np.all(np.isfinite(p)) or p[0] <= 0 or p[1] <= 0 or p[2] <= 0:
        return False
    if p[0] * p[1] - p[2] * p[2] <= margin * p[0] * p[1]:
        return False
    return bool(np.all(p[3:] * np.sign(nominal[3:]) >= 0))


class TwoLinkBaseModel(Dynamics):
    """The two-link arm in its base parameters; :attr:`pi` may be changed in place.

    Parameters
    ----------
    pi : array_like
        The five base parameters (:func:`base_parameters`), optionally followed by
        the joints' viscous friction b_a, b_b (N m s/rad) and Coulomb friction f_a,
        f_b (N m): the torque that moves the arm is u - b qd - f tanh(qd / V0).
    """

    n = 2

    def __init__(self, pi) -> None:
        self.pi = np.array(pi, dtype=float)
        if self.pi.shape not in ((NPI,), (NPI + NFR,)):
            raise ValueError(f"the two-link arm has {NPI} base parameters (and {NFR} of "
                             "friction)")

    @property
    def friction(self) -> bool:
        """Whether the model carries joint friction (nine parameters)."""
        return self.pi.shape[0] > NPI

    @classmethod
    def of(cls, model: TwoLinkModel) -> TwoLinkBaseModel:
        """The same arm as ``model``, bit for bit."""
        return cls(base_parameters(*model.params))

    def __repr__(self) -> str:
        return f"TwoLinkBaseModel(pi={self.pi.tolist()})"

    @property
    def compiled(self) -> bool:
        return True

    def clone(self) -> TwoLinkBaseModel:
        return TwoLinkBaseModel(self.pi)  # its pi is someone's own to change

    @property
    def accel_kernel(self) -> tuple[AccelFn, np.ndarray]:
        return base_accel, self.pi

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        p = self.pi
        c = np.cos(q[1])
        m12 = p[1] + p[2] * c
        return np.array([[p[0] + p[1] + 2.0 * p[2] * c, m12], [m12, p[1]]])

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        b = regressor(q, qd, np.zeros(2)) @ self.pi[:NPI]
        if self.friction:
            qd = np.asarray(qd, float)
            b = b + self.pi[NPI:NPI + 2] * qd + self.pi[NPI + 2:] * np.tanh(qd / V0)
        return b
