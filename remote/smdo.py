"""Super-twisting sliding-mode disturbance observer (paper eqs. 4-7).

With ``e1 = q2 - qhat2``::

    qhat2_dot = -Mbar^-1(q1) [Cbar(q1, q2) q2 + Gbar(q1)]
                + l1 |e1|^(1/2) sgn(e1) + l2 e1 + k etahat
    etahat_dot = l3 sgn(e1) + l4 e1 - l5 etahat        (variant "printed", eq. 6)
    etahat_dot = k (l3 sgn(e1) + l4 e1 - l5 etahat)    (variant "k_scaled", as eq. 9 implies)
    tauhat = k Mbar(q1) etahat                          (eq. 7)

It runs on the remote side on the sampled measurements, so it is integrated
with explicit Euler at the sample rate: the standard digital implementation of
a super-twisting observer (a higher-order scheme buys nothing across the
discontinuous sgn term).  ``sgn(0) = 0``.

The model term depends only on the measured samples, never on the observer's
own state, so it is evaluated for a whole chunk at once; only the recursion
runs per sample, compiled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from telerecon.jit import njit
from telerecon.robot.dynamics import Dynamics, per_joint


@njit(cache=True, nogil=True)  # beside the observers, as the plant (engine.run_cases)
def _smdo_run(f, qd, lam, k, k_scaled, dt, qd_hat, eta_hat, out_qd_hat, out_eta):
    n = qd.shape[1]
    for i in range(qd.shape[0]):
        for j in range(n):
            out_qd_hat[i, j] = qd_hat[j]
            out_eta[i, j] = eta_hat[j]
        for j in range(n):
            l1, l2, l3, l4, l5 = lam[0, j], lam[1, j], lam[2, j], lam[3, j], lam[4, j]
            e1 = qd[i, j] - qd_hat[j]
            s = np.sign(e1)
            dq = f[i, j] + l1 * np.sqrt(abs(e1)) * s + l2 * e1 + k * eta_hat[j]
            de = l3 * s + l4 * e1 - l5 * eta_hat[j]
            if k_scaled:
                de *= k
            qd_hat[j] += dt * dq
            eta_hat[j] += dt * de


@dataclass
class SmdoChunk:
    """Output of :meth:`SMDO.step` for a chunk of N samples."""

    eta_hat: np.ndarray  #: estimate of eta = k^-1 M^-1 tau, (N, n) (rad/s^2 / k)
    tau_hat: np.ndarray  #: estimated input torque k Mbar eta_hat, (N, n) (N m)
    qd_hat: np.ndarray  #: the observer's velocity estimate, (N, n) (rad/s)


class SMDO:
    """The remote-side torque estimator as a stage.

    Parameters
    ----------
    model : Dynamics
        Nominal model (Mbar, Cbar, Gbar).
    lambdas : sequence of 5 floats
        l1 ... l5.
    k : float
        Scale of eta (eta = k^-1 M^-1 tau).
    variant : {"printed", "k_scaled"}
        Reading of the etahat equation.
    dt : float
        Sample step (s).
    qd0 : array_like
        Initial velocity estimate qhat2(0) = qd(0) (rad/s); etahat(0) = 0.
    """

    def __init__(self, model: Dynamics, lambdas, k: float, variant: str, dt: float, qd0) -> None:
        if variant not in ("printed", "k_scaled"):
            raise ValueError(f"unknown SMDO variant {variant!r}")
        self.model = model
        # one row per lambda, one column per joint
        self.lam = np.stack([per_joint(v, model.n, f"lambda{i + 1}")
                             for i, v in enumerate(lambdas)])
        self.k = float(k)
        self.k_scaled = variant == "k_scaled"
        self.dt = float(dt)
        self.qd_hat = np.array(qd0, dtype=float)
        self.eta_hat = np.zeros(model.n)

    def step(self, q: np.ndarray, qd: np.ndarray) -> SmdoChunk:
        """Consume measured samples ``q``, ``qd`` (N, n); return the estimates at those samples."""
        n_s = len(q)
        f = self.model.accel_batch(q, qd, np.zeros_like(q))  # -Mbar^-1 (Cbar q2 + Gbar)
        out_qd = np.empty((n_s, self.model.n))
        out_eta = np.empty((n_s, self.model.n))
        _smdo_run(f, np.ascontiguousarray(qd), self.lam, self.k, self.k_scaled, self.dt,
                  self.qd_hat, self.eta_hat, out_qd, out_eta)
        M = self.model.mass_matrix_batch(q)
        tau_hat = self.k * np.einsum("nij,nj->ni", M, out_eta)
        return SmdoChunk(eta_hat=out_eta, tau_hat=tau_hat, qd_hat=out_qd)

    def step_one(self, q: np.ndarray, qd: np.ndarray, out: SmdoChunk) -> SmdoChunk:
        """:meth:`step` for one sample (the live remote's tick) into the (1, n) arrays of
        ``out`` (and :meth:`buffers`' scratch): nothing allocated, the same numbers."""
        f, zero, M, e = self._scratch
        self.model.accel_batch_into(q, qd, zero, f)
        _smdo_run(f, qd, self.lam, self.k, self.k_scaled, self.dt, self.qd_hat, self.eta_hat,
                  out.qd_hat, out.eta_hat)
        self.model.mass_matrix_batch_into(q, M)
        np.einsum("nij,nj->ni", M, out.eta_hat, out=e)
        np.multiply(self.k, e, out=out.tau_hat)
        return out

    def buffers(self) -> SmdoChunk:
        """The (1, n) arrays :meth:`step_one` writes into."""
        n = self.model.n
        self._scratch = (np.zeros((1, n)), np.zeros((1, n)), np.zeros((1, n, n)),
                         np.zeros((1, n)))
        return SmdoChunk(eta_hat=np.zeros((1, n)), tau_hat=np.zeros((1, n)),
                         qd_hat=np.zeros((1, n)))
