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

from telerecon.channel.libc import (
    c32_3,
    c64_6,
    kernel_stamp,
    monotonic,
    recv_one,
    sleep_until,
)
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


# ------------------------------------------------------------------ the tick loop

#: libc's functions in the loop's FN: clock_gettime, clock_nanosleep, recvmsg, sendto, poll,
#: __errno_location
FN_CLOCK, FN_SLEEP, FN_RECV, FN_SEND, FN_POLL, FN_ERRNO = range(6)
LIBC = ("clock_gettime", "clock_nanosleep", "recvmsg", "sendto", "poll", "__errno_location")
#: the loop's integer state I (kept between calls; the node reads and writes it on a return)
(I_K, I_STEPS, I_PHASE, I_CUR, I_M, I_PLANT_K, I_WPOS, I_TRUTH_N, I_LOG_N, I_SENT,
 I_COMMANDS, I_TICKS, I_MISSES, I_LATE_N, I_HAVE_CMD, I_REF_CMD, I_FD, I_ADDRLEN, I_PERIOD,
 I_KIND, I_MAX_AGE, I_SHIFT, I_HELD, I_RX_LEN, I_LOCKSTEP, I_CMD_SEQ, I_BLK_N) = range(27)
I_SIZE = 27
#: its float state F
(F_EPOCH, F_OFFSET, F_DT, F_T1, F_T2, F_SEQ_F, F_SHIFT_NEXT, F_LATE, F_RX_T, F_DUE,
 F_YIELD_S) = range(11)
F_SIZE = 11
#: phases of a real-time tick: sleeping to it, reading what came, running its chunk
PH_WAIT, PH_DRAIN, PH_CHUNK = range(3)
#: why the loop returned: the run is done; a moment for Python (stop, a signal, a long
#: sleep); a datagram in RX that is not a well-formed one of ours (I_RX_LEN bytes, arrived
#: F_RX_T, for ``_take``); a file block full or the disturbance block used up; the
#: realtime -> monotonic shift is due for a new reading; the lateness buffer is full
R_DONE, R_YIELD, R_DATAGRAM, R_FILES, R_SHIFT, R_LATE = range(6)


@njit(cache=True, inline="always")
def _now(FN, ts):  # pragma: no cover - compiled
    """``time.monotonic()`` (FN[FN_CLOCK] may be a stand-in with clock_gettime's signature)."""
    return monotonic(FN[FN_CLOCK], ts)


@njit(cache=True, inline="always")
def _recv(FN, I, F, ts, msg, ctrl):  # pragma: no cover - compiled
    """One datagram into RX (its length in I_RX_LEN, its arrival in F_RX_T, as
    ``realtime.arrival`` gives it); 0, or -1 when none waits, or -2 when the arrival
    needs a new shift (the datagram is then held: I_HELD)."""
    r = recv_one(FN[FN_RECV], FN[FN_ERRNO], I[I_FD], msg, len(ctrl))
    if r < 0:
        return -1
    I[I_RX_LEN] = r
    return _stamp(FN, I, F, ts, msg, ctrl)


@njit(cache=True, inline="always")
def _stamp(FN, I, F, ts, msg, ctrl):  # pragma: no cover - compiled
    """The datagram's arrival into F_RX_T: its kernel stamp taken to the monotonic clock by
    the shift in I_SHIFT, or now where it has none; -2 when the shift is due first."""
    ns = kernel_stamp(msg, ctrl)
    now = _now(FN, ts)
    if ns >= 0 and now >= F[F_SHIFT_NEXT]:
        I[I_HELD] = 1
        return -2
    F[F_RX_T] = now if ns < 0 else float(ns + I[I_SHIFT]) * 1e-9
    I[I_HELD] = 0
    return 0


@njit(cache=True, inline="always")
def _next(FN, I, F, ts, msg, ctrl):  # pragma: no cover - compiled
    """The held datagram, stamped now that the shift is new, or the next one (_recv)."""
    if I[I_HELD] != 0:
        return _stamp(FN, I, F, ts, msg, ctrl)
    return _recv(FN, I, F, ts, msg, ctrl)


@njit(cache=True, inline="always")
def _take_fast(I, F, rx, rxf, rxq, prefix, cmdraw, cmdlog):  # pragma: no cover - compiled
    """RemoteNode._take of a well-formed COMMAND (length, the first 8 bytes, every float
    finite) or, in lockstep, TICK: 1 (a command taken), 2 (a TICK: its seq in I_RX_LEN's
    place is rxq[0]), 0 (not one: Python's ``_take`` decides)."""
    size = I[I_RX_LEN]
    csize = len(cmdraw)
    if size == csize:
        for i in range(8):
            if rx[i] != prefix[i]:
                return 0
        nf = (csize - 20) // 8  # t_send and the payload
        for i in range(nf):
            x = rxf[i]
            if not x - x == 0.0:
                return 0
        seq = rxq[0]
        t_send = rxf[0]
        t_rx = F[F_RX_T] + F[F_OFFSET]
        I[I_COMMANDS] += 1
        if cmdlog.shape[1] == 3:
            j = I[I_LOG_N]
            cmdlog[j, 0] = float(seq)
            cmdlog[j, 1] = t_send
            cmdlog[j, 2] = t_rx
            I[I_LOG_N] = j + 1
        if I[I_HAVE_CMD] == 0 or t_send > F[F_T1]:
            for i in range(csize):
                cmdraw[i] = rx[i]
            I[I_HAVE_CMD] = 1
            F[F_T1] = t_send
            F[F_T2] = t_rx
            I[I_CMD_SEQ] = np.int64(seq)
            F[F_SEQ_F] = float(seq)
        return 1
    if size == 36 and I[I_LOCKSTEP] != 0:
        for i in range(8):
            if rx[i] != prefix[8 + i]:
                return 0
        if rxf[0] - rxf[0] == 0.0 and rxf[1] - rxf[1] == 0.0:
            return 2
    return 0


@njit(cache=True, inline="always")
def _one(FN, I, F, ts, k, t_tick, ref, tickargs, dgram, dg_seq, dg_tsend, addr, truth, blk,
         blk_t):  # pragma: no cover - compiled
    """RemoteNode._run_fused of tick k: FusedTick.run, the truth row, the datagram sent, and
    with a logger (blk holds more than one row) its row of the logger's block."""
    (A, kp, kd, lam, S, qd_hat, eta_hat, nom, mc, friction, wblock, R, t, X, pay) = tickargs
    ti = I[I_TRUTH_N] if truth.shape[1] > 1 else -1  # (1, 1): no truth file
    tr = truth
    if I[I_KIND] == 0:
        tick_twolink(A, kp, kd, lam, S, qd_hat, eta_hat, nom, mc, wblock, R, t, X, pay, tr,
                     ref, I[I_PLANT_K], I[I_WPOS], t_tick, F[F_T1], F[F_T2], F[F_SEQ_F], ti)
    else:
        tick_mujoco(A, kp, kd, lam, S, qd_hat, eta_hat, nom, friction, wblock, R, t, X, pay,
                    tr, ref, I[I_PLANT_K], I[I_WPOS], t_tick, F[F_T1], F[F_T2], F[F_SEQ_F],
                    ti)
    I[I_PLANT_K] += 1
    I[I_WPOS] += 1
    if ti >= 0:
        I[I_TRUTH_N] = ti + 1
    if k % I[I_PERIOD] == 0:
        dg_seq[0] = k
        dg_tsend[0] = _now(FN, ts) + F[F_OFFSET]
        c64_6(FN[FN_SEND], I[I_FD], dgram.ctypes.data, len(dgram), 0, addr.ctypes.data,
              I[I_ADDRLEN])
        I[I_SENT] += 1
    if blk.shape[1] > 1:  # RemoteNode._log_fused
        j = I[I_BLK_N]
        for r in range(R.shape[0]):
            for c in range(R.shape[2]):
                blk[r, j, c] = R[r, 0, c]
        blk_t[j] = t[0]
        I[I_BLK_N] = j + 1


@njit(cache=True, inline="always")
def _room(I, truth, cmdlog, wrows, blk):  # pragma: no cover - compiled
    """Whether a tick (and a command's log row) fits: its truth block, the command log's
    and the logger's have a row left, and the disturbance block a draw."""
    return (I[I_WPOS] < wrows and (truth.shape[1] == 1 or I[I_TRUTH_N] < truth.shape[0])
            and (cmdlog.shape[1] != 3 or I[I_LOG_N] < cmdlog.shape[0])
            and (blk.shape[1] == 1 or I[I_BLK_N] < blk.shape[1]))


@njit(cache=True, inline="always")
def _commanded(I, F, t_tick):  # pragma: no cover - compiled
    """RemoteNode._commanded: a command came, not older than I_MAX_AGE ticks (< 0: any
    age; Python's round is numpy's rint, half to even)."""
    return I[I_HAVE_CMD] != 0 and (I[I_MAX_AGE] < 0
                                   or np.rint((t_tick - F[F_T1]) / F[F_DT]) <= I[I_MAX_AGE])


@njit(cache=True, nogil=True)  # its sleeps and waits leave a logging thread the GIL
def remote_loop(FN, I, F, L, ts, msg, ctrl, rx, rxf, rxq, prefix, cmdraw, cmdref, ref0,
                tickargs, dgram, dg_seq, dg_tsend, addr, tickdg, tick_seq, tick_t, truth,
                cmdlog, wrows, blk, blk_t):  # pragma: no cover - compiled
    """RemoteNode.run's ticks in one call, for as long as Python need not act: sleep to
    each tick, read the commands that came (libc's recvmsg, the kernel's arrival
    stamps), run the fused tick (a late one's catch-up chunk too) and send the state
    datagram, count ticks, lateness and misses as Ticker does; in lockstep, wait on the
    socket (poll) and run tick k on the relay's TICK k, as ``_run_lockstep`` does.
    Returns why it stopped (R_*); the state in I, F and the buffers goes on where it was.
    """
    if I[I_LOCKSTEP] != 0:
        return _lockstep(FN, I, F, ts, msg, ctrl, rx, rxf, rxq, prefix, cmdraw, cmdref,
                         ref0, tickargs, dgram, dg_seq, dg_tsend, addr, tickdg, tick_seq,
                         tick_t, truth, cmdlog, wrows, blk, blk_t)
    t_enter = _now(FN, ts)
    epoch, dt = F[F_EPOCH], F[F_DT]
    while I[I_K] < I[I_STEPS]:
        k = I[I_K]
        if I[I_PHASE] == PH_WAIT:
            due = epoch + k * dt
            F[F_DUE] = due
            while True:
                now = _now(FN, ts)
                # Python looks at stop() and runs its signal handlers: every F_YIELD_S
                if now - t_enter > F[F_YIELD_S]:
                    return R_YIELD
                ahead = due - now
                if ahead <= 0:
                    break
                if ahead > 0.05:  # (Ticker.wait sleeps 50 ms at most between stop()s)
                    return R_YIELD
                if sleep_until(FN[FN_SLEEP], due, ts):
                    return R_YIELD  # a signal: its handler runs in Python
            I[I_PHASE] = PH_DRAIN
        if I[I_PHASE] == PH_DRAIN:
            while True:
                if not _room(I, truth, cmdlog, wrows, blk):
                    return R_FILES
                r = _next(FN, I, F, ts, msg, ctrl)
                if r == -1:
                    break
                if r == -2:
                    return R_SHIFT
                if _take_fast(I, F, rx, rxf, rxq, prefix, cmdraw, cmdlog) == 0:
                    return R_DATAGRAM
            due = F[F_DUE]
            F[F_LATE] = max(0.0, _now(FN, ts) - due)
            m = np.int64(np.floor((_now(FN, ts) - epoch) / dt)) - k + 1
            I[I_M] = min(max(m, 1), I[I_STEPS] - k)
            I[I_CUR] = k
            base = epoch + F[F_OFFSET]
            I[I_REF_CMD] = 1 if _commanded(I, F, base + k * dt) else 0
            I[I_PHASE] = PH_CHUNK
        base = epoch + F[F_OFFSET]
        ref = cmdref if I[I_REF_CMD] != 0 else ref0
        while I[I_CUR] < k + I[I_M]:
            if not _room(I, truth, cmdlog, wrows, blk):
                return R_FILES
            j = I[I_CUR]
            _one(FN, I, F, ts, j, base + j * dt, ref, tickargs, dgram, dg_seq, dg_tsend, addr,
                 truth, blk, blk_t)
            I[I_CUR] = j + 1
        # Ticker.record
        m = I[I_M]
        I[I_TICKS] += m
        L[I[I_LATE_N]] = F[F_LATE]
        I[I_LATE_N] += 1
        passed = np.int64(np.floor((_now(FN, ts) - epoch) / dt))
        I[I_MISSES] += max(0, min(m, passed - k))
        I[I_K] = k + m
        I[I_PHASE] = PH_WAIT
        if I[I_LATE_N] == len(L):
            return R_LATE
        if I[I_K] < I[I_STEPS] and not _room(I, truth, cmdlog, wrows, blk):
            # a block full, or the disturbance's used up: Python's flush and refill now,
            # after this tick, not at the next one's wake-up (which then found no room)
            return R_FILES
    return R_DONE


@njit(cache=True, inline="always")
def _lockstep(FN, I, F, ts, msg, ctrl, rx, rxf, rxq, prefix, cmdraw, cmdref, ref0,
              tickargs, dgram, dg_seq, dg_tsend, addr, tickdg, tick_seq, tick_t, truth, cmdlog,
              wrows, blk, blk_t):  # pragma: no cover - compiled
    """RemoteNode._run_lockstep: wait on the socket (up to 0.2 s, then back to Python),
    take what came in its order, and run tick k on TICK k, then say so with a TICK."""
    pfd = np.zeros(1, np.int64)  # struct pollfd: fd, events POLLIN (1), revents
    pfd[0] = I[I_FD] | (1 << 32)
    dt = F[F_DT]
    while I[I_K] < I[I_STEPS]:
        if not _room(I, truth, cmdlog, wrows, blk):
            return R_FILES
        r = _next(FN, I, F, ts, msg, ctrl)
        if r == -2:
            return R_SHIFT
        if r == -1:
            if c32_3(FN[FN_POLL], pfd.ctypes.data, 1, 200) <= 0:
                return R_YIELD  # nothing for 0.2 s, or a signal
            continue
        what = _take_fast(I, F, rx, rxf, rxq, prefix, cmdraw, cmdlog)
        if what == 0:
            return R_DATAGRAM
        k = I[I_K]
        if what == 2 and np.int64(rxq[0]) == k:
            t_tick = float(k * dt)
            _one(FN, I, F, ts, k, t_tick, cmdref if _commanded(I, F, t_tick) else ref0,
                 tickargs, dgram, dg_seq, dg_tsend, addr, truth, blk, blk_t)
            tick_seq[0] = k
            tick_t[0] = k * dt
            c64_6(FN[FN_SEND], I[I_FD], tickdg.ctypes.data, len(tickdg), 0, addr.ctypes.data,
                  I[I_ADDRLEN])
            I[I_TICKS] += 1
            I[I_K] = k + 1
            if (k + 1) % YIELD_TICKS == 0:
                return R_YIELD  # Python looks at stop() and runs its signal handlers
    return R_DONE


#: a lockstep loop goes back to Python every this many steps (its peers keep it busy)
YIELD_TICKS = 128
