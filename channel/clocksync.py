"""The remote's clock offset from the command/state exchange (NTP's four time stamps).

When the remote and the local side run on two hosts their monotonic clocks
differ by an unknown offset (seconds, from boot times) and drift apart slowly
(crystal frequencies differ by tens of ppm).  A sample's age needs the
remote's send time on the local clock, so the local side estimates the offset
from the traffic it already has:

* the local side sends a command at ``t1`` (local clock, s);
* the remote receives it at ``t2`` (remote clock) and, in its next state
  packet, sent at ``t3`` (remote clock), echoes ``t1`` and ``t2``;
* the local side receives that state packet at ``t4`` (local clock).

With ``theta`` the remote clock minus the local clock, and ``u`` and ``w``
the one-way delays up (local to remote) and down (remote to local)::

    t2 - t1 = u + theta          t4 - t3 = w - theta
    offset  = ((t2 - t1) + (t3 - t4)) / 2 = theta - (w - u) / 2
    delay   = (t4 - t1) - (t3 - t2)       = u + w

The remote's residence time ``t3 - t2`` cancels out of both.  What does not
cancel is the asymmetry ``w - u``: one exchange's offset is wrong by half of
it, and since both one-way delays are non-negative, by at most
``delay / 2``.  Queueing makes delays asymmetric and random (a packet that
waited behind others in one direction), so the error of an exchange grows
with its delay; the exchange with the smallest delay is the one least
disturbed by queueing, and its ``delay / 2`` bounds its error.  That is NTP's
clock filter, what :class:`ClockSync` does: among the last ``window``
exchanges it takes the offset of the one with the smallest delay.  An
average would carry the mean asymmetry (and every outlier) into the estimate.

A *fixed* asymmetry (a link that is slower one way, e.g. the paper's delay on
the feedback path only) cannot be seen from time stamps at all: it is a
property of the path, and it biases every exchange alike by half of it.  If
it is known, pass it as ``asymmetry`` (``w - u``, s) and it is corrected.

Optionally (``drift_window``) the frequency difference of the two clocks is
estimated by a Theil-Sen line (the median of pairwise slopes, robust to
outliers) through one minimum-delay exchange per block of
``drift_window / 16`` seconds, over the last ``drift_window`` seconds;
:meth:`ClockSync.estimate_at` then carries the offset forward from the
exchange it comes from to the time asked, which matters after a gap in the
exchanges (50 ppm is 1.5 ms in 30 s).

A sample the remote stamped ``t_s`` (remote clock) is, at local time ``t``,
``age = t - (t_s - offset)`` old (:meth:`ClockSync.age`).
"""

from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np

#: blocks in a drift window (one minimum-delay point each)
DRIFT_BLOCKS = 16
#: blocks needed before a drift is estimated (a quarter of the window)
DRIFT_MIN_BLOCKS = 4


def offsets(t1, t2, t3, t4) -> tuple[np.ndarray, np.ndarray]:
    """Offset and round-trip delay of each exchange, vectorised.

    Parameters
    ----------
    t1, t4 : array_like of float
        Send time of the command and receive time of the reply (local clock, s).
    t2, t3 : array_like of float
        Receive time of the command and send time of the reply (remote clock, s).
        The four broadcast together.

    Returns
    -------
    theta : numpy.ndarray of float64
        ``((t2 - t1) + (t3 - t4)) / 2``, the remote clock minus the local clock (s).
    delta : numpy.ndarray of float64
        ``(t4 - t1) - (t3 - t2)``, the round-trip delay without the remote's
        residence time (s).

    Notes
    -----
    The same operations in the same order as :meth:`ClockSync.add`, so the two
    agree bit for bit.  No exchange is checked or filtered here.
    """
    t1, t2, t3, t4 = (np.asarray(t, dtype=np.float64) for t in (t1, t2, t3, t4))
    theta = ((t2 - t1) + (t3 - t4)) / 2
    delta = (t4 - t1) - (t3 - t2)
    return theta, delta


def _theil_sen(x: list[float], y: list[float]) -> float:
    """Median of the slopes between every two points with distinct x.

    The estimator of ``scipy.stats.theilslopes(y, x).slope``, bit for bit
    (tests/test_clocksync.py checks it): scipy takes the pairs with
    ``x_j > x_i``, and a pair's slope is the same quotient either way round.
    Kept by hand because it runs inside a live node's 1 ms tick, when a drift
    block closes: on 16 points this takes ~55 us, scipy's ~500 us (it also
    computes the intercept and a confidence interval, with ``norm.ppf``), half
    a tick, and importing scipy.stats would add ~0.3 s to a node's start.
    """
    xa, ya = np.asarray(x), np.asarray(y)
    i, j = np.triu_indices(xa.size, k=1)
    dx = xa[j] - xa[i]
    keep = dx != 0
    return float(np.median((ya[j] - ya[i])[keep] / dx[keep]))


class ClockSync:
    """Minimum-delay estimate of the remote clock's offset (the NTP clock filter).

    Feed it every exchange with :meth:`add`; read :attr:`offset` (or
    :meth:`estimate_at`) and use :meth:`age` for a sample's age.  See the module
    docstring for the method and why the minimum-delay exchange is the one to
    trust.  Pure Python, O(1) amortised per exchange.

    Parameters
    ----------
    window : int, optional
        Exchanges the minimum is taken over (the last ``window`` accepted ones).
        At one exchange per 1 ms tick the default is the last 64 ms.  The error
        left is about half the smallest delay in the window, ~ J / (2 window)
        for an exponential jitter of mean J: a jittery link wants ~1 s of
        exchanges (1024 at 1 kHz keeps J = 0.2 s under 1 ms), at the price
        of following a clock step that much later.
    tolerance : float, optional
        A round-trip delay below ``-tolerance`` (s) is rejected as impossible;
        between ``-tolerance`` and 0 it is time-stamp rounding and accepted.
    max_delay : float, optional
        Exchanges with a round-trip delay above this (s) are rejected, e.g. a
        state packet echoing a command from before a restart.  Default: no limit.
    asymmetry : float, optional
        Known fixed asymmetry of the path, down minus up one-way delay (s),
        added back as ``asymmetry / 2``.  0 assumes a symmetric path.
    drift_window : float or None, optional
        Seconds of local time over which the clocks' frequency difference is
        estimated; None (the default) assumes none.

    Attributes
    ----------
    samples : int
        Exchanges accepted.
    rejected : int
        Exchanges rejected by :meth:`add`.
    reasons : collections.Counter
        Rejected exchanges by reason (``"non-finite"``, ``"t3 before t2"``,
        ``"negative delay"``, ``"delay above max_delay"``).
    """

    def __init__(self, window: int = 64, tolerance: float = 1e-6,
                 max_delay: float = math.inf, asymmetry: float = 0.0,
                 drift_window: float | None = None) -> None:
        if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
            raise ValueError(f"window must be a whole number of exchanges >= 1, got {window!r}")
        if not (math.isfinite(tolerance) and tolerance >= 0):
            raise ValueError(f"tolerance must be a finite number of seconds >= 0, "
                             f"got {tolerance!r}")
        if math.isnan(max_delay) or max_delay <= 0:
            raise ValueError(f"max_delay must be a number of seconds > 0, got {max_delay!r}")
        if not math.isfinite(asymmetry):
            raise ValueError(f"asymmetry must be a finite number of seconds, got {asymmetry!r}")
        if drift_window is not None and not (math.isfinite(drift_window) and drift_window > 0):
            raise ValueError(f"drift_window must be a number of seconds > 0 or None, "
                             f"got {drift_window!r}")
        self.window, self.tolerance, self.max_delay = int(window), tolerance, max_delay
        self.asymmetry, self.drift_window = asymmetry, drift_window
        self.samples = 0
        self.rejected = 0
        self.reasons: Counter[str] = Counter()
        # (index, delta, theta, local mid-time), delta increasing from the left:
        # the front is the minimum of the window (a monotonic deque)
        self._mins: deque[tuple[int, float, float, float]] = deque()
        self._drift = 0.0
        # drift blocks: the minimum-delay exchange of the block being filled,
        # and the (mid-time, theta) of the last DRIFT_BLOCKS closed ones
        self._block_start: float | None = None
        self._block_best: tuple[float, float, float] | None = None
        self._block_x: deque[float] = deque(maxlen=DRIFT_BLOCKS)
        self._block_y: deque[float] = deque(maxlen=DRIFT_BLOCKS)

    def add(self, t1: float, t2: float, t3: float, t4: float) -> bool:
        """Take one exchange; False (and counted in :attr:`rejected`) if it is not plausible.

        Parameters
        ----------
        t1, t4 : float
            Command sent, reply received (local clock, s).
        t2, t3 : float
            Command received, reply sent (remote clock, s).

        Returns
        -------
        bool
            Whether the exchange was accepted.  A rejected one changes nothing
            but the counts.  Not plausible: a time stamp that is NaN or infinite,
            ``t3 < t2`` (the reply sent before the command arrived), a round-trip
            delay below ``-tolerance`` (which with ``t3 >= t2`` also covers
            ``t4 < t1``) or above ``max_delay``.
        """
        t1, t2, t3, t4 = float(t1), float(t2), float(t3), float(t4)
        reason = None
        if not (math.isfinite(t1) and math.isfinite(t2) and math.isfinite(t3)
                and math.isfinite(t4)):
            reason = "non-finite"
        else:
            # as in offsets(), operation for operation
            theta = ((t2 - t1) + (t3 - t4)) / 2
            delta = (t4 - t1) - (t3 - t2)
            if t3 < t2:
                reason = "t3 before t2"
            elif delta < -self.tolerance:
                reason = "negative delay"
            elif delta > self.max_delay:
                reason = "delay above max_delay"
        if reason is not None:
            self.rejected += 1
            self.reasons[reason] += 1
            return False
        index = self.samples
        self.samples += 1
        mid = (t1 + t4) / 2
        mins = self._mins
        # a newer exchange with a delay as small or smaller outlives the older ones
        while mins and mins[-1][1] >= delta:
            mins.pop()
        mins.append((index, delta, theta, mid))
        while mins[0][0] <= index - self.window:
            mins.popleft()
        if self.drift_window is not None:
            self._add_drift_point(delta, theta, mid)
        return True

    def _add_drift_point(self, delta: float, theta: float, mid: float) -> None:
        """Keep the minimum-delay exchange per block; refit the drift when a block closes."""
        block = self.drift_window / DRIFT_BLOCKS
        if self._block_start is None:
            self._block_start = mid
        elif mid - self._block_start >= block:
            if self._block_best is not None:
                _, b_theta, b_mid = self._block_best
                self._block_x.append(b_mid)
                self._block_y.append(b_theta)
                if len(self._block_x) >= DRIFT_MIN_BLOCKS:
                    self._drift = _theil_sen(list(self._block_x), list(self._block_y))
            self._block_start, self._block_best = mid, None
        if self._block_best is None or delta < self._block_best[0]:
            self._block_best = (delta, theta, mid)

    @property
    def offset(self) -> float | None:
        """Remote clock minus local clock (s) from the minimum-delay exchange; None before any."""
        if not self._mins:
            return None
        return self._mins[0][2] + self.asymmetry / 2

    @property
    def delay(self) -> float | None:
        """Round-trip delay (s) of the exchange behind :attr:`offset`; None before any.

        Its half bounds the error of :attr:`offset`, except for a fixed
        asymmetry of the path (see the module docstring).
        """
        return self._mins[0][1] if self._mins else None

    @property
    def drift(self) -> float:
        """Rate at which the offset changes (s per s, 1e-6 = 1 ppm); 0 until estimated."""
        return self._drift

    def estimate_at(self, t_local: float) -> float | None:
        """Offset (s) at local time ``t_local``: :attr:`offset` carried forward by :attr:`drift`.

        Without a drift model (or before it has enough blocks) this is :attr:`offset`.
        """
        if not self._mins:
            return None
        _, _, theta, mid = self._mins[0]
        return theta + self.asymmetry / 2 + self._drift * (t_local - mid)

    def age(self, t_sample_remote: float, t_local_now: float) -> float:
        """Age (s) at local time ``t_local_now`` of a sample the remote stamped ``t_sample_remote``.

        ``t_local_now - (t_sample_remote - estimate_at(t_local_now))``.  RuntimeError
        before any exchange: without one, a remote time stamp means nothing here.
        """
        theta = self.estimate_at(t_local_now)
        if theta is None:
            raise RuntimeError("no clock exchange accepted yet: the remote's offset is unknown")
        return t_local_now - (t_sample_remote - theta)

    def stats(self) -> dict:
        """The estimate and the counts, JSON-ready (offset, delay, drift in s; None before any)."""
        return {"offset": self.offset, "delay": self.delay, "drift": self._drift,
                "samples": self.samples, "rejected": self.rejected,
                "reasons": dict(sorted(self.reasons.items()))}
