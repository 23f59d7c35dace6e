"""The remote's PD law, in one place: the plant runs it, the twin and the cascade model it.

The remote controller holds, over each step, the torque::

    tau = kp (q_r - q) + kd (qd_r - qd) + w

with per-joint gains kp (N m/rad) and kd (N m s/rad), the reference (q_r,
qd_r) the remote has received, the measured state (q, qd) and a disturbance
w (N m).  Three forms of it are used:

``torque``
    tau_PD = kp (q_r - q) + kd (qd_r - qd): the plant adds w to it, the twin
    adds its estimate of w.
``residual``
    w = tau - kp (q_r - q) - kd (qd_r - qd): what the PD law does not explain
    of a torque, i.e. the disturbance plus the model error when tau is the
    SMDO's tauhat.  The twin and the predicted-input cascade read it off the
    received sample.
``with_residual``
    tau = w + kp (q_r - q) + kd (qd_r - qd): the torque whose residual is w;
    the predicted-input cascade feeds it to a stage driven by an estimate.

Each formula is written once, as a plain function of scalars or arrays (numpy
broadcasting for the vectorised methods of :class:`PDLaw`), and compiled from
the same source as an inlined numba function for the hot loops: ``pd_torque``
and ``pd_residual`` take one joint's gains and values.
The operation order is part of the definition (floating point does not
reassociate), which is why the residual is not ``tau - torque(...)``.

Numba caches a loop that inlines these by the loop's own file: after editing
this one, clear the ``__pycache__`` of the modules that use it.
"""

from __future__ import annotations

import numpy as np

from telerecon.jit import njit
from telerecon.robot.dynamics import per_joint


def _torque(kp, kd, q_r, q, qd_r, qd):
    """kp (q_r - q) + kd (qd_r - qd) (N m)."""
    return kp * (q_r - q) + kd * (qd_r - qd)


def _residual(kp, kd, tau, q_r, q, qd_r, qd):
    """tau - kp (q_r - q) - kd (qd_r - qd) (N m)."""
    return tau - kp * (q_r - q) - kd * (qd_r - qd)


def _with_residual(kp, kd, w, q_r, q, qd_r, qd):
    """w + kp (q_r - q) + kd (qd_r - qd) (N m)."""
    return w + kp * (q_r - q) + kd * (qd_r - qd)


#: one joint's PD torque, compiled and inlined into the loops that call it
pd_torque = njit(inline="always", cache=True)(_torque)
#: one joint's residual tau - PD, compiled and inlined
pd_residual = njit(inline="always", cache=True)(_residual)


class PDLaw:
    """The remote's PD law with per-joint gains.

    Parameters
    ----------
    kp : float or sequence of float
        Proportional gain, one value or one per joint (N m/rad).
    kd : float or sequence of float
        Derivative gain, one value or one per joint (N m s/rad).
    n : int
        Number of joints.

    Attributes
    ----------
    kp, kd : numpy.ndarray
        The gains, shape (n,).

    Notes
    -----
    The methods broadcast: the angles and velocities (rad, rad/s) and torques
    (N m) may be (n,) or (N, n).
    """

    def __init__(self, kp, kd, n: int) -> None:
        self.kp = per_joint(kp, n, "controller.kp")
        self.kd = per_joint(kd, n, "controller.kd")

    def __repr__(self) -> str:
        return f"PDLaw(kp={self.kp.tolist()}, kd={self.kd.tolist()})"

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.kp.shape[0]

    def torque(self, q_r, q, qd_r, qd) -> np.ndarray:
        """The PD torque kp (q_r - q) + kd (qd_r - qd) (N m)."""
        return _torque(self.kp, self.kd, q_r, q, qd_r, qd)

    def residual(self, tau, q_r, q, qd_r, qd) -> np.ndarray:
        """What the law does not explain of ``tau``: tau - kp (q_r - q) - kd (qd_r - qd) (N m)."""
        return _residual(self.kp, self.kd, tau, q_r, q, qd_r, qd)

    def with_residual(self, w, q_r, q, qd_r, qd) -> np.ndarray:
        """The torque whose residual is ``w``: w + kp (q_r - q) + kd (qd_r - qd) (N m)."""
        return _with_residual(self.kp, self.kd, w, q_r, q, qd_r, qd)
