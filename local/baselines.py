"""The baselines a practitioner tries first: show the received sample, or extrapolate it.

None uses a model, the torque estimate or any gain; each reads only the
samples that have arrived and their age a (s)::

    hold          x1 = q(t - a),                               x2 = qd(t - a)
    extrapolate   x1 = q(t - a) + a qd(t - a),                 x2 = qd(t - a)
    extrapolate2  x1 = q(t - a) + a qd(t - a) + a^2/2 acc,     x2 = qd(t - a) + a acc

``hold`` is what an operator sees with no observer at all (a zero-order
hold of the link); ``extrapolate`` assumes the joints kept the velocity they
had when the sample was sent; ``extrapolate2`` assumes they kept the
acceleration ``acc`` estimated from the last two *distinct* samples in use::

    acc = (qd_1 - qd_0) / (s_1 - s_0)

where sample 1 is the one in use, sample 0 the distinct sample in use before
it, and s_i their send times (s).  The send time is the step minus the
sample's age, so the difference is right under a varying delay, jitter,
loss (s_1 - s_0 spans the gap) and reordering (the link only ever hands over
the newest sample by send stamp, and a duplicate has the stamp of the one in
use, so it is not a new sample).  Until a second distinct sample has arrived,
acc = 0: ``extrapolate2`` is ``extrapolate`` then.  The acceleration comes
from the measured velocities, not from second differences of the angles, so a
motion of constant acceleration is extrapolated exactly.

Before the first sample arrives, and wherever the link has no usable sample
(one older than ``local.max_age``), every baseline shows the local side's
initial guess (``sim.q0``, ``sim.qd0``), as the observers start from it.
Every comparison of the observers includes these, because a method that
does not beat them is not worth its model.
"""

from __future__ import annotations

import numpy as np

from telerecon.jit import njit
from telerecon.local.observers import ObserverChunk

#: method name -> order of the extrapolation (0: hold the sample, 1: constant velocity,
#: 2: constant acceleration); the names are telerecon.local.registry.BASELINES
ORDERS = {"hold": 0, "extrapolate": 1, "extrapolate2": 2}


@njit(cache=True, nogil=True)
def _extrapolate(order, k0, dt, valid, age, q, qd, x0, xd0, cur_s, cur_v, prev_s, prev_v,
                 has, out1, out2):  # pragma: no cover - compiled
    """:meth:`Extrapolation.step` sample by sample (the live local side's one tick).

    The same operations, in the same order, as the vectorised step: ``a = age dt``,
    ``x1 = q + a qd + 0.5 a a acc``, ``x2 = qd + a acc`` with ``acc = (qd_1 - qd_0) /
    ((s_1 - s_0) dt)`` of the last two distinct samples in use.  ``has`` = (a sample in
    use carried, the distinct one before it carried); ``cur_s``, ``prev_s`` their send
    steps (one element), ``cur_v``, ``prev_v`` their velocities.
    """
    n = q.shape[1]
    for i in range(valid.shape[0]):
        if not valid[i]:
            for j in range(n):
                out1[i, j] = x0[j]
                out2[i, j] = xd0[j]
            continue
        A = age[i]
        a = A * dt
        if order == 0:
            for j in range(n):
                out1[i, j] = q[i, j]
                out2[i, j] = qd[i, j]
        elif order == 1:
            for j in range(n):
                out1[i, j] = q[i, j] + a * qd[i, j]
                out2[i, j] = qd[i, j]
        else:
            s = k0 + i - A  # the send step of the sample in use
            if has[0] and s != cur_s[0]:  # a new distinct sample: the one in use is before it
                prev_s[0] = cur_s[0]
                for j in range(n):
                    prev_v[j] = cur_v[j]
                has[1] = True
            ds = (float(s) - float(prev_s[0])) * dt
            for j in range(n):
                acc = (qd[i, j] - prev_v[j]) / ds if has[1] else 0.0
                out1[i, j] = q[i, j] + a * qd[i, j] + 0.5 * a * a * acc
                out2[i, j] = qd[i, j] + a * acc
            cur_s[0] = s
            for j in range(n):
                cur_v[j] = qd[i, j]
            has[0] = True


class Extrapolation:
    """A baseline as a stage: received samples in, estimates out (vectorised).

    Orders 0 and 1 keep no state; order 2 keeps the last two distinct samples
    in use (send step and velocity) from one chunk to the next.

    Parameters
    ----------
    order : {0, 1, 2}
        0 holds the received sample; 1 extrapolates it at constant velocity;
        2 at constant acceleration (see the module's docstring).
    dt : float
        Step (s): a sample ``age`` steps old is ``age * dt`` seconds old.
    x0, xd0 : array_like
        What is shown before the first sample arrives (rad, rad/s).
    """

    #: array code, safe to step on a thread beside the compiled observers
    compiled = True
    blown_at = None  # nothing to blow up: it shows what arrived

    def __init__(self, order: int, dt: float, x0, xd0) -> None:
        if order not in (0, 1, 2):
            raise ValueError(f"an extrapolation has order 0, 1 or 2, not {order!r}")
        self.order = order
        self.dt = float(dt)
        self.x0 = np.asarray(x0, dtype=float)
        self.xd0 = np.asarray(xd0, dtype=float)
        # steps consumed so far: the step index of the next chunk's first row (an array:
        # a BaselineGroup's compiled tick counts it in place)
        self._kk = np.zeros(1, np.int64)
        # order 2: (send step, qd) of the sample in use [0] and of the distinct one before
        # it [1], and whether each exists: arrays the compiled one-tick path and
        # _acceleration both update in place
        n = len(self.x0)
        self._s = np.zeros(2, np.int64)
        self._v = np.zeros((2, n))
        self._has = np.zeros(2, np.bool_)

    @property
    def _k(self) -> int:
        return int(self._kk[0])

    @_k.setter
    def _k(self, k: int) -> None:
        self._kk[0] = k

    def step_into(self, received: dict[str, np.ndarray], out1: np.ndarray,
                  out2: np.ndarray) -> None:
        """:meth:`step` for the live local side's tick, compiled, into ``out1``, ``out2``
        (C-contiguous (N, n)); ``received`` as :meth:`Observer.step_into` takes it.  The
        same numbers as :meth:`step`."""
        valid = received["valid"]
        s, v = self._s, self._v
        _extrapolate(self.order, self._k, self.dt, valid, received["age"], received["q"],
                     received["qd"], self.x0, self.xd0, s[0:1], v[0], s[1:2], v[1], self._has,
                     out1, out2)
        self._k += len(valid)

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        """``valid``, ``age``, ``q``, ``qd`` of N steps to ``x1``, ``x2`` (N, n)."""
        got = np.asarray(received["valid"], dtype=bool)
        q, qd = received["q"], received["qd"]
        age = np.asarray(received["age"])
        a = (age * self.dt)[:, None]  # the sample's age (s)
        if self.order == 0:
            x1, x2 = q, qd
        elif self.order == 1:
            x1, x2 = q + a * qd, qd
        else:
            acc = self._acceleration(got, age, qd)
            x1, x2 = q + a * qd + 0.5 * a * a * acc, qd + a * acc
        self._k += len(got)
        g = got[:, None]
        return ObserverChunk(x1=np.where(g, x1, self.x0), x2=np.where(g, x2, self.xd0))

    def _acceleration(self, got: np.ndarray, age: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Per step (N, n): (qd_1 - qd_0) / (s_1 - s_0) of the last two distinct samples, else 0."""
        n_steps, n = qd.shape
        acc = np.zeros((n_steps, n))
        rows = np.flatnonzero(got)
        if rows.size == 0:
            return acc
        sent = (self._k + rows - age[rows]).astype(np.int64)  # send step of the sample in use
        v = qd[rows]
        # the carried sample in use leads the sequence, so a change at row 0 is seen
        lead = int(self._has[0])
        if lead:
            sent = np.concatenate([self._s[:1], sent])
            v = np.concatenate([self._v[:1], v])
        new = np.zeros(len(sent), dtype=bool)
        new[1:] = sent[1:] != sent[:-1]
        # for each position, where the sample in use started (0: the first of the sequence)
        start = np.maximum.accumulate(np.where(new, np.arange(len(sent)), 0))
        has_prev = start > 0
        p = np.maximum(start - 1, 0)  # the position of the distinct sample before it
        s0, v0 = sent[p].astype(float), v[p]
        if self._has[1]:  # before any change here, it is the carried one
            s0 = np.where(has_prev, s0, float(self._s[1]))
            v0 = np.where(has_prev[:, None], v0, self._v[1])
            has_prev = np.ones_like(has_prev)
        ds = (sent - s0) * self.dt
        a = np.where(has_prev[:, None], (v - v0) / np.where(has_prev, ds, 1.0)[:, None], 0.0)
        acc[rows] = a[lead:]
        # carry the sample in use and its predecessor to the next chunk
        last = len(sent) - 1
        self._s[0], self._v[0], self._has[0] = sent[last], v[last], True
        if start[last] > 0:
            k = start[last] - 1
            self._s[1], self._v[1], self._has[1] = sent[k], v[k], True
        return acc


class BaselineGroup:
    """Baselines stepped one tick inside the observers' group call (local/fasttick.py
    ``_one_group``): their state stacked, each :class:`Extrapolation`'s arrays views of
    its row (so its own :meth:`~Extrapolation.step` goes on from it), ``slots[b]`` its row
    of the estimates block.  With none, arrays of no rows (the call's types)."""

    def __init__(self, baselines: list[Extrapolation], slots: list[int], n: int) -> None:
        B = len(baselines)
        self.orders = np.array([b.order for b in baselines], np.int64)
        self.k = np.array([b._k for b in baselines], np.int64)
        self.x0 = np.array([b.x0 for b in baselines], float).reshape(B, n)
        self.xd0 = np.array([b.xd0 for b in baselines], float).reshape(B, n)
        self.s = np.array([b._s for b in baselines], np.int64).reshape(B, 2)
        self.v = np.array([b._v for b in baselines], float).reshape(B, 2, n)
        self.has = np.array([b._has for b in baselines], np.bool_).reshape(B, 2)
        self.slot = np.array(slots, np.int64)
        for i, b in enumerate(baselines):
            b._kk, b._s, b._v, b._has = self.k[i:i + 1], self.s[i], self.v[i], self.has[i]

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """What the group call takes, in its order."""
        return (self.orders, self.k, self.x0, self.xd0, self.s, self.v, self.has, self.slot)
