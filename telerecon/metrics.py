"""Scores of a run.

All integrals are left-rectangle sums over the samples ``t_i = i dt``,
``i = 0 ... N-1`` (the horizon [0, T)), matching how the observers are stepped.

* ``ise_q``: the paper's Table 1 metric, ``int ||q - x1||^2 dt`` (rad^2 s).
* ``ise_qd``: the same for velocity (rad^2/s).
* ``peak_q_err``: the largest ``|q_j - x1_j|`` over joints for ``t >= 2d`` (rad),
  the error once the start-up transient (nothing received before d, then one
  window of history) is over.
* ``diverged`` / ``diverged_at``: the first time any joint's angle error
  exceeds ``metrics.diverge_threshold`` (rad; default pi, an estimate more than
  half a turn from the truth).  A diverged method has ``ise_q``, ``ise_qd`` and
  ``peak_q_err`` of None: the number would describe the blow-up, not the
  observer.
* ``params`` (a method that identifies parameters, e.g. ``adaptive``): ``names``,
  the ``identified`` values in use at the last step, the remote's ``true``
  ones, their ``rel_error`` ``|identified - true| / |true|`` there, and
  ``converged_at`` (s), the first time after which the relative error stays
  within ``tolerance`` (5 %) to the end of the run (None if it does not end
  within it; with a truth of 0 only the exact value is within).
* SMDO ``tau_rel_rmse``: per joint, ``rms(tau - tauhat) / rms(tau)`` over the
  whole run; ``tau_rel_rmse_settled`` the same for ``t >= 2d``, which leaves
  out the start-up torque spike that the rate-limited estimator cannot follow.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from telerecon.jit import njit


@njit(cache=True, error_model="numpy")
def _observer_sums(q, qd, x1, x2, settle, threshold, acc):  # pragma: no cover - compiled
    """Add one chunk to ``acc`` = [sum |e1|^2, sum |e2|^2, max |e1| from row ``settle`` on].

    Returns the first row beyond ``threshold`` (-1 if none).  The sums run in
    row order and carry over from chunk to chunk, so any chunking of a run adds
    the same numbers in the same order: the result is the same bit for bit.
    """
    s1 = acc[0]
    s2 = acc[1]
    peak = acc[2]
    bad = -1
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            e1 = q[i, j] - x1[i, j]
            e2 = qd[i, j] - x2[i, j]
            s1 += e1 * e1
            s2 += e2 * e2
            a = abs(e1)
            if not a <= threshold:  # also catches NaN
                if bad < 0:
                    bad = i
            elif i >= settle and a > peak:
                peak = a
    acc[0] = s1
    acc[1] = s2
    acc[2] = peak
    return bad


@njit(cache=True)
def _torque_sums(tau, tau_hat, settle, out):  # pragma: no cover - compiled
    """Add one chunk to ``out`` (4, n): sum (tau - tau_hat)^2 and sum tau^2, all rows and
    rows from ``settle`` on."""
    n = tau.shape[1]
    for i in range(tau.shape[0]):
        for j in range(n):
            e = tau[i, j] - tau_hat[i, j]
            out[0, j] += e * e
            out[1, j] += tau[i, j] * tau[i, j]
            if i >= settle:
                out[2, j] += e * e
                out[3, j] += tau[i, j] * tau[i, j]


def _settle_row(t: np.ndarray, delay: float, dt: float) -> int:
    """The first row of ``t`` at or after 2d (len(t) if none): where start-up ends."""
    return int(np.searchsorted(t, 2.0 * delay - 1e-9 * dt))


class MethodScore:
    """The metrics of one observer, accumulated chunk by chunk (memory independent of T).

    Parameters
    ----------
    dt : float
        Step (s); the integrals are left-rectangle sums times ``dt``.
    delay : float
        Nominal delay d (s); ``peak_q_err`` is taken over ``t >= 2d``.
    threshold : float
        Angle error (rad) beyond which the method has diverged.
    """

    def __init__(self, dt: float, delay: float, threshold: float) -> None:
        self.dt, self.delay, self.threshold = dt, delay, threshold
        self.acc = np.zeros(3)
        self.diverged_at: float | None = None
        self.settled = False  # some row at t >= 2d has been seen

    def add(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray, x1: np.ndarray,
            x2: np.ndarray) -> None:
        """Score the next chunk: sample times ``t`` (N,), truth and estimate (N, n)."""
        if len(t) == 0:
            return
        settle = _settle_row(t, self.delay, self.dt)
        self.settled = self.settled or settle < len(t)
        bad = _observer_sums(q, qd, x1, x2, settle, self.threshold, self.acc)
        if bad >= 0 and self.diverged_at is None:
            self.diverged_at = round(float(t[bad]), 9)

    def result(self) -> dict[str, Any]:
        if self.diverged_at is not None:
            return {"ise_q": None, "ise_qd": None, "peak_q_err": None, "diverged": True,
                    "diverged_at": self.diverged_at}
        return {
            "ise_q": float(self.acc[0]) * self.dt,
            "ise_qd": float(self.acc[1]) * self.dt,
            "peak_q_err": float(self.acc[2]) if self.settled else None,
            "diverged": False,
            "diverged_at": None,
        }


class SMDOScore:
    """The SMDO's torque error, accumulated chunk by chunk (see :func:`smdo_metrics`)."""

    def __init__(self, n: int, dt: float, delay: float) -> None:
        self.dt, self.delay = dt, delay
        self.sums = np.zeros((4, n))
        self.settled = False

    def add(self, t: np.ndarray, tau: np.ndarray, tau_hat: np.ndarray) -> None:
        if len(t) == 0:
            return
        settle = _settle_row(t, self.delay, self.dt)
        self.settled = self.settled or settle < len(t)
        _torque_sums(tau, tau_hat, settle, self.sums)

    def result(self) -> dict[str, Any]:
        s = self.sums
        return {"tau_rel_rmse": _ratio(s[0], s[1]),
                "tau_rel_rmse_settled": _ratio(s[2], s[3]) if self.settled else None}


#: relative error within which an identified parameter counts as converged
PARAM_TOLERANCE = 0.05


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class ParamScore:
    """How one method's identified parameters approach the truth, chunk by chunk.

    Parameters
    ----------
    names : sequence of str
        The parameters, with their units (the observer's ``parameter_names``).
    truth : array_like or None
        The remote's true values (P,), in the same units; None where unknown
        (only the identified values are then reported).
    tolerance : float
        Relative error within which a parameter counts as converged.
    """

    def __init__(self, names, truth, tolerance: float = PARAM_TOLERANCE) -> None:
        self.names = [str(n) for n in names]
        self.truth = None if truth is None else np.asarray(truth, dtype=float)
        if self.truth is not None and self.truth.shape != (len(self.names),):
            raise ValueError(f"{len(self.names)} parameter names but a truth of shape "
                             f"{self.truth.shape}")
        self.tolerance = tolerance
        self.last: np.ndarray | None = None
        #: per parameter, the time from which it has stayed within tolerance (None: it
        #: was outside at the last row so far)
        self.since: list[float | None] = [None] * len(self.names)

    def add(self, t: np.ndarray, params: np.ndarray) -> None:
        """Score the next chunk: sample times ``t`` (N,) s, the values in use (N, P)."""
        if len(t) == 0:
            return
        self.last = np.array(params[-1], dtype=float)
        if self.truth is None:
            return
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.abs(params - self.truth) / np.abs(self.truth)
        rel[params == self.truth] = 0.0  # a truth of 0 identified exactly
        bad = ~(rel <= self.tolerance)  # NaN (a failed method, 0/0) is outside
        # per parameter the last row outside (-1: none in this chunk)
        last_bad = np.where(bad.any(axis=0), len(t) - 1 - np.argmax(bad[::-1], axis=0), -1)
        for k, b in enumerate(last_bad):
            if b < 0:
                if self.since[k] is None:
                    self.since[k] = round(float(t[0]), 9)
            else:
                self.since[k] = round(float(t[b + 1]), 9) if b + 1 < len(t) else None

    def result(self) -> dict[str, Any]:
        ident = None if self.last is None else self.last
        out: dict[str, Any] = {
            "names": self.names,
            "identified": None if ident is None else [_finite(v) for v in ident],
            "true": None if self.truth is None else self.truth.tolist(),
            "rel_error": None, "converged_at": None, "tolerance": self.tolerance}
        if self.truth is not None and ident is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.abs(ident - self.truth) / np.abs(self.truth)
            rel[ident == self.truth] = 0.0  # a truth of 0 identified exactly
            out["rel_error"] = [_finite(v) for v in rel]
            out["converged_at"] = list(self.since)
        return out


def param_metrics(names, truth, t: np.ndarray, params: np.ndarray,
                  tolerance: float = PARAM_TOLERANCE) -> dict[str, Any]:
    """``params`` of one method over a whole run (see :class:`ParamScore`)."""
    score = ParamScore(names, truth, tolerance)
    score.add(t, params)
    return score.result()


def method_metrics(t: np.ndarray, q: np.ndarray, qd: np.ndarray, x1: np.ndarray,
                   x2: np.ndarray, dt: float, delay: float, threshold: float) -> dict[str, Any]:
    """Metrics of one observer's estimate ``x1, x2`` of ``q, qd`` over a whole run."""
    score = MethodScore(dt, delay, threshold)
    score.add(t, q, qd, x1, x2)
    return score.result()


def _ratio(num: np.ndarray, den: np.ndarray) -> list[float | None]:
    # None where there is no ratio: no signal, or sums that overflowed (a diverged run)
    return [math.sqrt(a / b) if b > 0 and math.isfinite(a) and math.isfinite(b) else None
            for a, b in zip(num, den, strict=True)]


def smdo_metrics(t: np.ndarray, tau: np.ndarray, tau_hat: np.ndarray,
                 delay: float) -> dict[str, Any]:
    """Torque-estimate error of the SMDO, relative to the RMS torque, per joint."""
    dt = t[1] - t[0] if len(t) > 1 else 1.0
    score = SMDOScore(tau.shape[1], dt, delay)
    score.add(t, tau, tau_hat)
    return score.result()
