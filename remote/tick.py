"""The live remote's tick in one compiled call: plant step, SMDO step, datagram and truth row.

:meth:`RemotePipeline.step_one <telerecon.remote.pipeline.RemotePipeline.step_one>` and the
live node (:mod:`telerecon.remote.live`) step one sample a tick.  Done as separate stages
(the plant loop, the SMDO's accel, its recursion, the mass matrix, ``einsum``, a ``struct``
pack of the datagram, the truth row) that was a dozen calls into numba and numpy a tick,
each paying its set-up; here one kernel does all of it on preallocated arrays:

* the PD law and ``mj_step`` (:func:`telerecon.remote.plant._pd_loop`'s arithmetic);
* the SMDO (:func:`telerecon.remote.smdo._smdo_run`'s), its model term and mass matrix
  (the nominal model's own compiled functions, or the two-link arm's formula with
  numpy's operation order), and ``tau_hat = k Mbar eta_hat`` summed in the order numpy's
  ``einsum`` sums it (:func:`_einsum_dot`);
* the state datagram's payload, written in place into the buffer that is sent, and the
  truth file's row, written into its block.

Every number is the one the chunked path gives, bit for bit.  The two places where that
depends on numpy's build (its ``cos`` and ``einsum``'s summation order) are checked once
against numpy itself (:func:`fused_matches`); where they differ the pipeline
keeps its stage-by-stage tick.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import carray

from telerecon.jit import njit
from telerecon.remote.pd import pd_torque
from telerecon.robot.dynamics import (
    MujocoModel,
    TwoLinkModel,
    mujoco_accel,
    mujoco_friction_accel,
    twolink_accel,
)
from telerecon.robot.mjc import call2, call3, f64_pointer

#: rows of the one-sample block R (each (1, n)): the fields of a RemoteChunk but t
Q, QD, TAU, Q_REF, W, ETA_HAT, TAU_HAT, QD_HAT = range(8)
ROWS = 8
#: the plant's addresses in A: mj_step, mjModel, mjData, its qpos, qvel and ctrl
#: the nominal model's (MuJoCo) after them: mj_fullM, then its mass stages' count and list
A_STEP, A_M, A_D, A_QPOS, A_QVEL, A_CTRL, A_FULLM, A_NMASS, A_MASS0 = range(9)
#: the scalars in S: the SMDO's k, k_scaled (0 or 1), dt, then the plant's dt
S_K, S_KSCALED, S_DT, S_PLANT_DT = range(4)
#: scratch rows of X ((n + 3, n)): the model term f, zeros (u), M eta, then M (n rows)
X_F, X_ZERO, X_E, X_M = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _einsum_dot(M, r, e, n):  # pragma: no cover - compiled
    """M[r] . e as ``np.einsum("nij,nj->ni")`` sums it (numpy's contiguous sum of
    products: two lanes of even and odd terms, blocks of eight added high to low, the
    lanes added last).  :func:`fused_matches` checks it against numpy."""
    a0 = 0.0
    a1 = 0.0
    j = 0
    while n - j >= 8:
        for u in range(3, -1, -1):
            a0 = M[r, j + 2 * u] * e[j + 2 * u] + a0
            a1 = M[r, j + 2 * u + 1] * e[j + 2 * u + 1] + a1
        j += 8
    while j < n:
        a0 = M[r, j] * e[j] + a0
        if j + 1 < n:
            a1 = M[r, j + 1] * e[j + 1] + a1
        j += 2
    return 0.0 + (a0 + a1)


@njit(cache=True, inline="always")
def _plant_step(A, kp, kd, wblock, wpos, R, t, ref, k, dt, n):  # pragma: no cover
    """One step of the plant loop (:func:`telerecon.remote.plant._pd_loop`) into R."""
    qpos = carray(f64_pointer(np.intp(A[A_QPOS])), n)
    qvel = carray(f64_pointer(np.intp(A[A_QVEL])), n)
    ctrl = carray(f64_pointer(np.intp(A[A_CTRL])), n)
    t[0] = k * dt
    for j in range(n):
        R[Q_REF, 0, j] = ref[j]
        R[W, 0, j] = wblock[wpos, j]
    for j in range(n):
        R[Q, 0, j] = qpos[j]
        R[QD, 0, j] = qvel[j]
        R[TAU, 0, j] = pd_torque(kp[j], kd[j], ref[j], qpos[j], ref[n + j], qvel[j]) + \
            R[W, 0, j]
        ctrl[j] = R[TAU, 0, j]
    call2(np.intp(A[A_STEP]), np.intp(A[A_M]), np.intp(A[A_D]))


@njit(cache=True, inline="always")
def _smdo_and_out(lam, S, qd_hat, eta_hat, R, X, pay, truth, ti, kk, t_tick, echo, n
                  ):  # pragma: no cover - compiled
    """The SMDO's recursion (``_smdo_run``) on the model term X[X_F] and M in X[X_M:],
    tau_hat, then the datagram's payload and truth row ``ti`` (none when ti < 0)."""
    k = S[S_K]
    dt = S[S_DT]
    for j in range(n):
        R[QD_HAT, 0, j] = qd_hat[j]
        R[ETA_HAT, 0, j] = eta_hat[j]
    for j in range(n):
        l1, l2, l3, l4, l5 = lam[0, j], lam[1, j], lam[2, j], lam[3, j], lam[4, j]
        e1 = R[QD, 0, j] - qd_hat[j]
        s = np.sign(e1)
        dq = X[X_F, j] + l1 * np.sqrt(abs(e1)) * s + l2 * e1 + k * eta_hat[j]
        de = l3 * s + l4 * e1 - l5 * eta_hat[j]
        if S[S_KSCALED] != 0.0:
            de *= k
        qd_hat[j] += dt * dq
        eta_hat[j] += dt * de
    eta = R[ETA_HAT, 0]
    for r in range(n):
        X[X_E, r] = _einsum_dot(X[X_M:], r, eta, n)
    for r in range(n):
        R[TAU_HAT, 0, r] = k * X[X_E, r]
    # STATE payload: t_sample, echo_t1, echo_t2, cmd_seq, q, qd, eta_hat, tau_hat
    pay[0] = t_tick
    pay[1] = echo[0]
    pay[2] = echo[1]
    pay[3] = echo[2]
    for j in range(n):
        pay[4 + j] = R[Q, 0, j]
        pay[4 + n + j] = R[QD, 0, j]
        pay[4 + 2 * n + j] = R[ETA_HAT, 0, j]
        pay[4 + 3 * n + j] = R[TAU_HAT, 0, j]
    if ti >= 0:  # the truth file's columns (remote.live.TRUTH)
        truth[ti, 0] = kk
        truth[ti, 1] = t_tick
        for j in range(n):
            truth[ti, 2 + j] = R[Q, 0, j]
            truth[ti, 2 + n + j] = R[QD, 0, j]
            truth[ti, 2 + 2 * n + j] = R[TAU, 0, j]
            truth[ti, 2 + 3 * n + j] = R[TAU_HAT, 0, j]
            truth[ti, 2 + 4 * n + j] = R[Q_REF, 0, j]
            truth[ti, 2 + 5 * n + j] = R[ETA_HAT, 0, j]


@njit(cache=True, inline="always")
def _twolink_mass(mc, q1, X):  # pragma: no cover - compiled
    """The two-link arm's M (TwoLinkModel.mass_matrix_batch: its constants mc, precomputed
    in its order, then the same products and sums with cos(q_b))."""
    cb = np.cos(q1)
    X[X_M, 0] = mc[0] + mc[1] * cb
    X[X_M, 1] = mc[2] + mc[3] * cb
    X[X_M + 1, 0] = X[X_M, 1]
    X[X_M + 1, 1] = mc[2]


@njit(cache=True, nogil=True)
def tick_twolink(A, kp, kd, lam, S, qd_hat, eta_hat, nom, mc, wblock, R, t, X, pay, truth,
                 ref, k, wpos, t_tick, t1, t2, cseq, ti):  # pragma: no cover - compiled
    """One tick with the analytic two-link arm as the SMDO's model."""
    n = R.shape[2]
    _plant_step(A, kp, kd, wblock, wpos, R, t, ref, k, S[S_PLANT_DT], n)
    twolink_accel(R[Q, 0], R[QD, 0], X[X_ZERO], nom, X[X_F])
    _twolink_mass(mc, R[Q, 0, 1], X)
    _smdo_and_out(lam, S, qd_hat, eta_hat, R, X, pay, truth, ti, float(k), t_tick,
                  (t1, t2, cseq), n)


@njit(cache=True, nogil=True)
def tick_mujoco(A, kp, kd, lam, S, qd_hat, eta_hat, nom, friction, wblock, R, t, X, pay,
                truth, ref, k, wpos, t_tick, t1, t2, cseq, ti):  # pragma: no cover - compiled
    """One tick with a MuJoCo-computed model (its compiled accel, then
    ``_mj_mass_batch``'s stages and mj_fullM) as the SMDO's."""
    n = R.shape[2]
    _plant_step(A, kp, kd, wblock, wpos, R, t, ref, k, S[S_PLANT_DT], n)
    if friction:
        mujoco_friction_accel(R[Q, 0], R[QD, 0], X[X_ZERO], nom, X[X_F])
    else:
        mujoco_accel(R[Q, 0], R[QD, 0], X[X_ZERO], nom, X[X_F])
    # M: the model's own data, as _mj_mass_batch fills it
    m_addr, d_addr = np.intp(nom[1]), np.intp(nom[2])
    qpos = carray(f64_pointer(np.intp(nom[3])), n)
    for j in range(n):
        qpos[j] = R[Q, 0, j]
    for s in range(int(A[A_NMASS])):
        call2(np.intp(A[A_MASS0 + s]), m_addr, d_addr)
    call3(np.intp(A[A_FULLM]), m_addr, d_addr, X.ctypes.data + X_M * n * 8)
    _smdo_and_out(lam, S, qd_hat, eta_hat, R, X, pay, truth, ti, float(k), t_tick,
                  (t1, t2, cseq), n)


def twolink_mass_constants(model: TwoLinkModel) -> np.ndarray:
    """(m11 without its cos term, the factor of cos in m11, m22, the factor of cos in m12):
    TwoLinkModel.mass_matrix_batch's scalars, formed as it forms them."""
    m_a, m_b, l_a, l_b, _ = model.params
    return np.array([(m_a + m_b) * l_a**2 + m_b * l_b**2, 2 * m_b * l_a * l_b, m_b * l_b**2,
                     m_b * l_a * l_b])


@functools.cache
def _einsum_agrees(n: int) -> bool:
    """Whether :func:`_einsum_dot` sums as numpy's ``einsum`` does for n joints, on random
    rows (run in Python: float64 products and sums are IEEE 754 there as compiled)."""
    rng = np.random.default_rng([n, 28])
    # magnitudes from 1e-6 to 1e6 and both signs: the summation order shows in the last bits
    M = rng.standard_normal((48, n, n)) * 10.0 ** rng.uniform(-6, 6, (48, n, n))
    eta = rng.standard_normal((48, n)) * 10.0 ** rng.uniform(-6, 6, (48, n))
    ref = np.einsum("nij,nj->ni", M, eta)
    dot = _einsum_dot.py_func
    return all(dot(M[i], r, eta[i], n) == ref[i, r]
               for i in range(len(M)) for r in range(n))


@functools.cache
def _cos_agrees() -> bool:
    """Whether numpy's cos (TwoLinkModel.mass_matrix_batch's) is the C library's, which
    the compiled code calls (and math.cos is)."""
    x = np.random.default_rng(30).uniform(-40.0, 40.0, 512)
    return bool(np.array_equal(np.cos(x), np.array([math.cos(v) for v in x.tolist()])))


def fused_matches(model) -> bool:
    """Whether the fused tick's M (two-link) and tau_hat are numpy's (the chunked SMDO's
    ``mass_matrix_batch`` and ``einsum``) on this machine: then it is used."""
    return _einsum_agrees(model.n) and (not isinstance(model, TwoLinkModel) or _cos_agrees())


def supported(model) -> bool:
    """Whether the fused tick can run this SMDO model (a compiled one)."""
    return isinstance(model, TwoLinkModel) or (isinstance(model, MujocoModel)
                                               and model.compiled)
