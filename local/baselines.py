"""The baselines a practitioner tries first: show the received sample, or extrapolate it.

Neither uses a model, the torque estimate or any gain; each reads only the
newest sample that has arrived and its age a (s)::

    hold         x1 = q(t - a),                  x2 = qd(t - a)
    extrapolate  x1 = q(t - a) + a qd(t - a),    x2 = qd(t - a)

``hold`` is what an operator sees with no observer at all (a zero-order
hold of the link); ``extrapolate`` assumes the joints kept the velocity they
had when the sample was sent.  Before the first sample arrives both show the
local side's initial guess (``sim.q0``, ``sim.qd0``), as the observers start
from it.  Every comparison of the observers includes these two, because a
method that does not beat them is not worth its model.
"""

from __future__ import annotations

import numpy as np

from telerecon.local.observers import ObserverChunk

#: method name -> order of the extrapolation (0: hold the sample, 1: constant velocity)
ORDERS = {"hold": 0, "extrapolate": 1}


class Extrapolation:
    """A baseline as a stage: received samples in, estimates out (vectorised, no state).

    Parameters
    ----------
    order : {0, 1}
        0 holds the received sample; 1 extrapolates it at constant velocity.
    dt : float
        Step (s): a sample ``age`` steps old is ``age * dt`` seconds old.
    x0, xd0 : array_like
        What is shown before the first sample arrives (rad, rad/s).
    """

    #: array code, safe to step on a thread beside the compiled observers
    compiled = True
    blown_at = None  # nothing to blow up: it shows what arrived

    def __init__(self, order: int, dt: float, x0, xd0) -> None:
        if order not in (0, 1):
            raise ValueError(f"an extrapolation has order 0 or 1, not {order!r}")
        self.order = order
        self.dt = float(dt)
        self.x0 = np.asarray(x0, dtype=float)
        self.xd0 = np.asarray(xd0, dtype=float)

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        """``valid``, ``age``, ``q``, ``qd`` of N steps to ``x1``, ``x2`` (N, n)."""
        got = np.asarray(received["valid"], dtype=bool)[:, None]
        q, qd = received["q"], received["qd"]
        x1 = q + (received["age"] * self.dt)[:, None] * qd if self.order else q
        return ObserverChunk(x1=np.where(got, x1, self.x0), x2=np.where(got, qd, self.xd0))
