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

from typing import Any

import numpy as np


def method_metrics(t: np.ndarray, q: np.ndarray, qd: np.ndarray, x1: np.ndarray,
                   x2: np.ndarray, dt: float, delay: float, threshold: float) -> dict[str, Any]:
    """Metrics of one observer's estimate ``x1, x2`` of ``q, qd``."""
    e1 = q - x1
    e2 = qd - x2
    bad = np.flatnonzero(np.any(~(np.abs(e1) <= threshold), axis=1))
    if bad.size:
        return {"ise_q": None, "ise_qd": None, "peak_q_err": None, "diverged": True,
                "diverged_at": round(float(t[bad[0]]), 9)}
    settled = t >= 2.0 * delay
    peak = float(np.max(np.abs(e1[settled]))) if settled.any() else None
    return {
        "ise_q": float(np.sum(e1 * e1) * dt),
        "ise_qd": float(np.sum(e2 * e2) * dt),
        "peak_q_err": peak,
        "diverged": False,
        "diverged_at": None,
    }


def _rel_rmse(tau: np.ndarray, tau_hat: np.ndarray) -> list[float | None]:
    num = np.sqrt(np.mean((tau - tau_hat) ** 2, axis=0))
    den = np.sqrt(np.mean(tau**2, axis=0))
    return [float(a / b) if b > 0 else None for a, b in zip(num, den, strict=True)]


def smdo_metrics(t: np.ndarray, tau: np.ndarray, tau_hat: np.ndarray,
                 delay: float) -> dict[str, Any]:
    """Torque-estimate error of the SMDO, relative to the RMS torque, per joint."""
    settled = t >= 2.0 * delay
    return {
        "tau_rel_rmse": _rel_rmse(tau, tau_hat),
        "tau_rel_rmse_settled": _rel_rmse(tau[settled], tau_hat[settled]) if settled.any()
        else None,
    }
