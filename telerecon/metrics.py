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
* SMDO ``tau_rel_rmse``: per joint, ``rms(tau - tauhat) / rms(tau)`` over the
  whole run; ``tau_rel_rmse_settled`` the same for ``t >= 2d``, which leaves
  out the start-up torque spike that the rate-limited estimator cannot follow.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def _observer_sums(q, qd, x1, x2, settle, threshold):  # pragma: no cover - compiled
    """One pass: sum |e1|^2, sum |e2|^2, max |e1| from ``settle`` on, first row beyond threshold."""
    s1 = 0.0
    s2 = 0.0
    peak = 0.0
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
    return s1, s2, peak, bad


@njit(cache=True)
def _torque_sums(tau, tau_hat, settle):  # pragma: no cover - compiled
    """Per joint: sum (tau - tau_hat)^2 and sum tau^2, over all rows and from ``settle`` on."""
    n = tau.shape[1]
    out = np.zeros((4, n))
    for i in range(tau.shape[0]):
        for j in range(n):
            e = tau[i, j] - tau_hat[i, j]
            out[0, j] += e * e
            out[1, j] += tau[i, j] * tau[i, j]
            if i >= settle:
                out[2, j] += e * e
                out[3, j] += tau[i, j] * tau[i, j]
    return out


def method_metrics(t: np.ndarray, q: np.ndarray, qd: np.ndarray, x1: np.ndarray,
                   x2: np.ndarray, dt: float, delay: float, threshold: float) -> dict[str, Any]:
    """Metrics of one observer's estimate ``x1, x2`` of ``q, qd``."""
    settle = int(np.searchsorted(t, 2.0 * delay - 1e-9 * dt))
    s1, s2, peak, bad = _observer_sums(q, qd, x1, x2, settle, threshold)
    if bad >= 0:
        return {"ise_q": None, "ise_qd": None, "peak_q_err": None, "diverged": True,
                "diverged_at": round(float(t[bad]), 9)}
    return {
        "ise_q": s1 * dt,
        "ise_qd": s2 * dt,
        "peak_q_err": float(peak) if settle < len(t) else None,
        "diverged": False,
        "diverged_at": None,
    }


def _ratio(num: np.ndarray, den: np.ndarray) -> list[float | None]:
    return [math.sqrt(a / b) if b > 0 else None for a, b in zip(num, den, strict=True)]


def smdo_metrics(t: np.ndarray, tau: np.ndarray, tau_hat: np.ndarray,
                 delay: float) -> dict[str, Any]:
    """Torque-estimate error of the SMDO, relative to the RMS torque, per joint."""
    dt = t[1] - t[0] if len(t) > 1 else 1.0
    settle = int(np.searchsorted(t, 2.0 * delay - 1e-9 * dt))
    sums = _torque_sums(tau, tau_hat, settle)
    return {
        "tau_rel_rmse": _ratio(sums[0], sums[1]),
        "tau_rel_rmse_settled": _ratio(sums[2], sums[3]) if settle < len(t) else None,
    }
