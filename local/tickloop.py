"""The live local side's wait for its tick in one compiled call: sleep, read, stamp.

:class:`~telerecon.local.node.LocalNode`'s Python loop (``Node.run``) waits for each tick
with :meth:`Ticker.wait <telerecon.channel.realtime.Ticker.wait>` (``time.sleep`` in
slices, then ``realtime.drain``: a poll and a ``recvmsg`` per datagram, its ancillary data
searched in Python) and asks :meth:`Ticker.due` how many ticks are due.  :func:`local_wait`
does the same in one call to libc through :mod:`telerecon.channel.libc`: clock_nanosleep
to the tick (TIMER_ABSTIME), recvmsg with MSG_DONTWAIT of every datagram waiting, each with
its kernel arrival stamp taken to the monotonic clock by the once-a-second shift, into a
block of rows; then the tick's lateness and the ticks due.  It reads the clock where the
Python loop reads it, in the same order, so that with a stand-in clock both loops see the
same times (tests/test_local_loop.py).  Where the commands follow a pure reference (no
operator: ``LocalNode._cmd_ref``) it also builds the tick's command datagram in place and
sends it (``LocalNode._command``'s bytes: the reference's row evaluated in the loop where
fasttick compiles the reference, else ahead, in blocks Python refills); Python then runs
the rest of the tick (``_after_command``).

Without clock sync it also feeds each well-formed STATE as it reads it (``LocalNode._feed``
and ``OnlineLocal.accept``: the latency, the receive log's row, a probe's reply, the
duplicate record as an open-addressing table pruned as ``OnlineLocal._prune`` prunes the
dict, the reordered, the newest sample's values): per datagram that was a bytes object, a
header unpack, a finite test and a dozen attribute updates in Python.  What it did reaches
the node's own counters, histogram and file at :meth:`Waiter.sync` (before the console
reads them, when its block is full, at the end); the newest stamp, which the tick's step
reads, at once.  Every other datagram is left in the block for Python's ``_feed``, which
counts it by the reason ``wire.decode`` gives.

In lockstep (:meth:`Waiter.run_lockstep`, where the observers are one compiled group and
the commands' reference is compiled) the same loop waits on the link's TICKs instead of
the clock (:func:`_lock_wait`): the commands a window ahead, stamped with t_ref as
``LocalNode._command`` stamps them in lockstep, the states fed, the tick stepped on its
TICK.  The local side's 20 s of ``ideal`` took 0.50 CPU-s there against 1.33 in
``LocalNode._run_lockstep``'s Python loop (22 Dec); tests/test_lockstep.py compares the
two byte for byte.
"""

from __future__ import annotations

import math
import sys
import time
import types

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.channel.libc import (
    aligned,
    c32_3,
    c64_6,
    kernel_stamp,
    libc_address,
    recv_one,
    sleep_until,
)
from telerecon.jit import njit
from telerecon.local.fasttick import (
    DIGEST,
    NO_EXT,
    ONE_GROUP,
    T_ADAPT,
    T_CHANGED,
    T_DOWN,
    T_FUTURE,
    T_REF,
    T_WENT_DOWN,
    _ref_at,
    ref_program,
)
from telerecon.logthread import LOG_ROWS
from telerecon.remote.tick import _now

#: libc's functions in FN, as remote/tick.py's loop has them (poll and sendto unused here)
LIBC = ("clock_gettime", "clock_nanosleep", "recvmsg", "sendto", "poll", "__errno_location")
FN_CLOCK, FN_SLEEP, FN_RECV, FN_SEND, FN_POLL, FN_ERRNO = range(6)
#: the wait's integer state I: the tick waited for, the steps, its phase, datagrams read
#: into the block so far, the socket, the shift (ns), a datagram held for a new shift, the
#: ticks due (the chunk's m); whether it sends the command, the first tick of the
#: reference's block, the tick whose command is sent (or whose row is to be evaluated),
#: the peer's address length; the fed datagrams' (_feed_state): whether it takes them, a
#: state datagram's length, rows of the block ``aux`` written,
#: the counts Python adds to its own (datagrams, packets, delivered, reordered, probe
#: replies), whether a newer sample came (its session and seq), entries of the duplicate
#: record and how many it holds before it is pruned; the last chunk's Ticker.record, done
#: at the next call's start (whether one is due, its first tick and ticks), the ticks and
#: misses Python adds to its TickStats, lateness values in ``aux``'s last column
(I_K, I_STEPS, I_PHASE, I_N, I_FD, I_SHIFT, I_HELD, I_M, I_CMD, I_REF_K0, I_CMD_I,
 I_ADDRLEN, I_FEED, I_STATE_LEN, I_AUX_N, I_DATAGRAMS, I_PACKETS, I_DELIVERED, I_REORDERED,
 I_PROBES, I_NEW, I_NEW_SESSION, I_NEW_SEQ, I_SEEN_N, I_SEEN_LIMIT, I_REC, I_REC_K, I_REC_M,
 I_TICKS, I_MISSES, I_LATE_N) = range(31)
#: the ticks it steps itself (:func:`_local_wait`): whether it does, whether a sample is in
#: hand (OnlineLocal._new set), the ticks stepped since Python last looked and their
#: counts (stats.future, down_ticks, link_downs), the estimates file's rows in its buffer,
#: the tick at which it returns whatever happens (the console's poll, stop())
(I_FAST, I_HAVE, I_FAST_N, I_FUTURE, I_DOWN_TICKS, I_WENT_DOWN, I_EST_N, I_BACK_K) = \
    range(31, 39)
#: the logger's rows it wrote (``lg``) and how many it may before Python hands them over
I_LOG_N, I_LOG_CAP = 39, 40
#: a catch-up it steps itself, tick by tick as LocalNode._after_command does one of up to
#: I_CATCH ticks (``CATCH_UP_BY_TICKS``; its ticks are I_M's): its first tick, and the
#: chunks (commands sent) since Python last looked
I_CHUNK_K, I_FAST_CMDS, I_CATCH = 41, 42, 43
#: lockstep (:func:`_lock_wait`): whether it is, how many ticks ahead the commands go
#: (``LOCKSTEP_WINDOW``), the commands sent so far
I_LOCK, I_AHEAD, I_SENT = 44, 45, 46
#: a step that left the rest of its tick to Python (T_ADAPT): whether Python has done it
#: (the loop goes on from the step's bookkeeping), and the step's T_* code meanwhile
I_RESUME, I_TCODE = 47, 48
I_SIZE = 49
#: its float state F: the epoch, dt, when the shift is due, the tick's lateness; the fed
#: datagrams': the clock offset, the stamp before which a reply is a probe's, the newest
#: stamp and the one in use at the last tick (OnlineLocal._stamp, _stamp_prev_tick), the
#: newest's t_send, how far before the newest stamp the duplicate record is pruned
(F_EPOCH, F_DT, F_SHIFT_NEXT, F_LATE, F_OFFSET, F_PROBE_BEFORE, F_STAMP, F_STAMP_PREV,
 F_NEW_TSEND, F_HORIZON) = range(10)
F_SIZE = 10
#: phases: sleeping to the tick, reading what came, sending the command
PH_WAIT, PH_DRAIN, PH_SEND, PH_STEP = range(4)
#: why it returned: the tick is due, its datagrams in the block (I_N of them), lateness
#: and m in F and I; a signal (its handler runs in Python); the tick is more than 50 ms
#: ahead (Python sleeps 50 ms, as Ticker.wait does, and looks at stop()); the shift is due
#: for a new reading (a datagram held); the block is full (Python takes its rows); the
#: command's reference row (tick I_CMD_I) is past the block (Python evaluates the next)
R_TICK, R_YIELD, R_SLEEP, R_SHIFT, R_FULL, R_REF = range(6)
#: (with I_FAST) ticks were stepped here (I_FAST_N of them, up to I_K): at I_BACK_K, at the
#: run's end or with the estimates' buffer full (then the next step waits for Python to
#: write it out); the twin's reference blocks do not hold
#: the tick to step (Python fills them, then calls again: the step is where it was)
R_FAST, R_TREF = 6, 7
#: (lockstep) nothing came for 0.2 s, or a signal: Python looks at stop() and its timeout
R_IDLE = 8
#: (with I_FAST) the tick's step left its rest to Python (adaptive's re-anchoring or new
#: model: ``AdaptiveTwin.loop_finish``), which then sets I_RESUME and calls again
R_ADAPT = 9
#: a TICK datagram's length (lockstep)
TICK_LEN = wire.size(wire.TICK, 0)
#: Ticker.wait sleeps 50 ms at most between looks at stop()
MAX_SLEEP_S = 0.05
#: a wait that steps the ticks itself returns this often (the console's poll, stop())
BACK_S = 0.02


@njit(cache=True, inline="always")
def _hash(session, seq, mask):  # pragma: no cover - compiled
    """The duplicate record's slot of (session, seq), both as uint64."""
    h = seq * np.uint64(0x9E3779B97F4A7C15) + session * np.uint64(0xC2B2AE3D27D4EB4F)
    return np.int64((h >> np.uint64(29)) & np.uint64(mask))


@njit(cache=True)
def seen_add(seen_k, seen_s, session, seq, stamp):  # pragma: no cover - compiled
    """OnlineLocal.accept's ``if key not in _seen: _seen[key] = stamp`` on the open
    addressing table ``seen_k`` ((C, 2) int64: session + 1, 0 where empty, and seq's bits)
    and ``seen_s`` (the stamps); whether the key was new.  C is a power of two."""
    mask = len(seen_s) - 1
    k0 = np.int64(session) + 1
    k1 = np.int64(seq)
    at = _hash(np.uint64(session), np.uint64(seq), mask)
    while seen_k[at, 0] != 0:
        if seen_k[at, 0] == k0 and seen_k[at, 1] == k1:
            return False
        at = (at + 1) & mask
    seen_k[at, 0] = k0
    seen_k[at, 1] = k1
    seen_s[at] = stamp
    return True


@njit(cache=True)
def seen_keep(seen_k, seen_s, old_k, old_s, horizon):  # pragma: no cover - compiled
    """The entries of ``old_k``, ``old_s`` stamped ``horizon`` or later into the (empty)
    table ``seen_k``, ``seen_s`` (OnlineLocal._prune's, and a table grown); how many."""
    n = 0
    for i in range(len(old_s)):
        if old_k[i, 0] != 0 and old_s[i] >= horizon:
            seen_add(seen_k, seen_s, np.uint64(old_k[i, 0] - 1), np.uint64(old_k[i, 1]),
                     old_s[i])
            n += 1
    return n


@njit(cache=True, inline="always")
def _feed_state(I, F, j, t4, rx, rxf, rxq, prefix, seen_k, seen_s, newv, aux
                ):  # pragma: no cover - compiled
    """LocalNode._feed of row ``j``, arrived at ``t4``, where it is a well-formed STATE
    (its length, its first 8 bytes, every float finite: what wire.decode accepts), without
    clock sync: its latency and receive-log row into ``aux``, then a probe's reply counted
    or OnlineLocal.accept of it (the duplicate record, the newest kept in ``newv``).
    Whether it was taken; a datagram it does not take goes to Python's ``_feed``."""
    size = I[I_STATE_LEN]
    for i in range(8):
        if rx[j, i] != prefix[i]:
            return False
    nf = (size - 20) // 8  # t_send and the payload
    for i in range(nf):
        x = rxf[j, i]
        if not x - x == 0.0:
            return False
    seq = rxq[j, 0]
    session = (np.uint64(rx[j, 8]) | (np.uint64(rx[j, 9]) << np.uint64(8)) |
               (np.uint64(rx[j, 10]) << np.uint64(16)) | (np.uint64(rx[j, 11]) << np.uint64(24)))
    t_send = rxf[j, 0]
    stamp = rxf[j, 1]
    off = F[F_OFFSET]
    g = I[I_AUX_N]
    aux[g, 0] = t4 - (t_send - off)  # the latency
    aux[g, 1] = float(seq)  # the receive log's row
    aux[g, 2] = t_send
    aux[g, 3] = t4
    I[I_AUX_N] = g + 1
    if stamp - off < F[F_PROBE_BEFORE]:
        I[I_PROBES] += 1
        return True
    I[I_DATAGRAMS] += 1
    I[I_PACKETS] += 1
    if seen_add(seen_k, seen_s, session, seq, stamp):
        I[I_SEEN_N] += 1
        I[I_DELIVERED] += 1
    if stamp < F[F_STAMP_PREV]:
        I[I_REORDERED] += 1
        return True
    if stamp > F[F_STAMP]:
        for i in range(nf - 1):
            newv[i] = rxf[j, 1 + i]
        F[F_STAMP] = stamp
        F[F_NEW_TSEND] = t_send
        I[I_NEW] = 1
        I[I_NEW_SESSION] = np.int64(session)
        I[I_NEW_SEQ] = np.int64(seq)
    return True


@njit(cache=True, inline="always")
def _drain_begins(I, F, seen_k, seen_s):  # pragma: no cover - compiled
    """The tick's reading begins (PH_DRAIN, the block empty).  The last tick's step made
    its newest stamp the one in use and pruned the duplicate record (OnlineLocal.step_one's
    end): what it did, done before the first accept since (the same stamp, the same
    record: the same outcome)."""
    I[I_PHASE] = PH_DRAIN
    I[I_N] = 0
    I[I_HELD] = 0
    F[F_STAMP_PREV] = F[F_STAMP]
    if I[I_FEED] != 0 and I[I_SEEN_N] > I[I_SEEN_LIMIT]:
        old_k, old_s = seen_k.copy(), seen_s.copy()
        seen_k[:] = 0
        I[I_SEEN_N] = seen_keep(seen_k, seen_s, old_k, old_s, F[F_STAMP] - F[F_HORIZON])


#: what :func:`_read_one` did: nothing waited, the state read was fed, the datagram read is
#: in the block's next row (not yet counted in I_N); else the R_* to return (R_FULL, R_SHIFT)
RD_EMPTY, RD_TAKEN, RD_KEPT = -1, -2, -3


@njit(cache=True, inline="always")
def _read_one(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, rxf, rxq, prefix, seen_k,
              seen_s, newv, aux):  # pragma: no cover - compiled
    """realtime.drain's step: one datagram (or the one held for a new shift) into the
    block's next row with its arrival (realtime.arrival), fed at once where it is a
    well-formed STATE and I_FEED says so (:func:`_feed_state`).  Returns RD_* or R_*."""
    j = I[I_N]
    if j == len(lens) or I[I_AUX_N] == len(aux):
        return R_FULL
    if I[I_HELD] == 0:
        iov[0] = rx[j].ctypes.data
        r = recv_one(FN[FN_RECV], FN[FN_ERRNO], I[I_FD], msg, len(ctrl))
        if r < 0:
            return RD_EMPTY
        lens[j] = r
    ns = kernel_stamp(msg, ctrl)
    if ns >= 0:
        if _now(FN, ts) >= F[F_SHIFT_NEXT]:
            I[I_HELD] = 1
            return R_SHIFT
        stamps[j] = float(ns + I[I_SHIFT]) * 1e-9
    else:
        stamps[j] = _now(FN, ts)
    I[I_HELD] = 0
    if I[I_FEED] != 0 and lens[j] == I[I_STATE_LEN] and \
            _feed_state(I, F, j, stamps[j], rx, rxf, rxq, prefix, seen_k, seen_s, newv, aux):
        return RD_TAKEN  # its row is free again
    return RD_KEPT


@njit(cache=True, inline="always")
def _wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd, cprog,
          addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux):  # pragma: no cover - compiled
    """Ticker.wait(k, stop, sock, inbox) and Ticker.due of tick I[I_K], then (I_CMD) the
    command of the chunk's newest tick sent: returns R_* (see there); the state in I and
    F goes on where it was on the next call.  With I_FEED, every well-formed STATE is fed
    as it is read (:func:`_feed_state`) and only the others are left in the block.  With
    I_REC, the last chunk's Ticker.record first (its clock reading is the next one the
    Python loop makes too)."""
    if I[I_REC] != 0:
        n = I[I_LATE_N]
        if n == len(aux):
            return R_FULL
        I[I_REC] = 0
        I[I_TICKS] += I[I_REC_M]
        aux[n, 4] = F[F_LATE]
        I[I_LATE_N] = n + 1
        passed = np.int64(np.floor((_now(FN, ts) - F[F_EPOCH]) / F[F_DT]))
        I[I_MISSES] += max(0, min(I[I_REC_M], passed - I[I_REC_K]))
    if I[I_PHASE] == PH_SEND:
        return _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, cprog, addr)
    if I[I_PHASE] == PH_WAIT:
        due = F[F_EPOCH] + I[I_K] * F[F_DT]
        while True:
            ahead = due - _now(FN, ts)
            if ahead <= 0:
                break
            if ahead > MAX_SLEEP_S:
                return R_SLEEP
            if sleep_until(FN[FN_SLEEP], due, ts):
                return R_YIELD  # a signal: its handler runs in Python
        _drain_begins(I, F, seen_k, seen_s)
    while True:  # realtime.drain, each datagram into a row of rx with its arrival
        r = _read_one(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, rxf, rxq, prefix,
                      seen_k, seen_s, newv, aux)
        if r == RD_EMPTY:
            break
        if r == RD_TAKEN:
            continue
        if r != RD_KEPT:
            return r
        I[I_N] += 1
    due = F[F_EPOCH] + I[I_K] * F[F_DT]
    F[F_LATE] = max(0.0, _now(FN, ts) - due)
    # Node.run's m: the ticks due (Ticker.due), at least this one, at most what is left
    m = np.int64(np.floor((_now(FN, ts) - F[F_EPOCH]) / F[F_DT])) - I[I_K] + 1
    I[I_M] = min(max(m, 1), I[I_STEPS] - I[I_K])
    if I[I_CMD] == 0:
        I[I_PHASE] = PH_WAIT
        return R_TICK
    I[I_PHASE] = PH_SEND
    I[I_CMD_I] = I[I_K] + I[I_M] - 1
    return _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, cprog, addr)


@njit(cache=True, inline="always")
def _lock_wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd, cprog,
               addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux):  # pragma: no cover - compiled
    """LocalNode._run_lockstep's wait for tick I[I_K]: the commands up to I_AHEAD ticks
    ahead sent (:func:`_send`, ``cprog``'s reference), then each datagram in its order fed
    (:func:`_feed_state`) until the link's TICK for this tick, waiting on the socket
    (poll, 0.2 s at most: then R_IDLE).  A TICK of another tick is dropped, as Python's
    loop drops it; what is neither a well-formed STATE nor TICK is left in the block for
    Python's ``_feed``.  On the TICK: R_TICK with I_M = 1 and the reference row of this
    tick (what its command carried) in ``cq[0]``."""
    if I[I_PHASE] == PH_WAIT:
        while I[I_SENT] < I[I_STEPS] and I[I_SENT] <= I[I_K] + I[I_AHEAD]:
            I[I_CMD_I] = I[I_SENT]
            _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, cprog, addr)
            I[I_SENT] += 1
            I[I_FAST_CMDS] += 1
        _drain_begins(I, F, seen_k, seen_s)
    pfd = np.zeros(1, np.int64)  # struct pollfd: fd, events POLLIN (1), revents
    pfd[0] = I[I_FD] | (1 << 32)
    while True:
        r = _read_one(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, rxf, rxq, prefix,
                      seen_k, seen_s, newv, aux)
        if r == RD_EMPTY:
            if c32_3(FN[FN_POLL], pfd.ctypes.data, 1, 200) <= 0:
                return R_IDLE
            continue
        if r == RD_TAKEN:
            continue
        if r != RD_KEPT:
            return r
        j = I[I_N]
        if lens[j] == TICK_LEN:  # a TICK as wire.decode takes it: its 8 bytes, finite
            tick = True
            for i in range(8):
                if rx[j, i] != prefix[8 + i]:
                    tick = False
            if tick and rxf[j, 0] - rxf[j, 0] == 0.0 and rxf[j, 1] - rxf[j, 1] == 0.0:
                if np.int64(rxq[j, 0]) == I[I_K]:
                    break
                continue
        I[I_N] = j + 1
    k = I[I_K]
    I[I_CMD_I] = k  # the reference row of this tick (TickReference's, as _send evaluates it)
    I[I_REF_K0] = k
    _ref_at(cprog, k * F[F_DT], cq[0], cqd[0])
    I[I_M] = 1
    I[I_PHASE] = PH_WAIT
    return R_TICK


# the one-tick step of the node's observers (local/fasttick.py ONE_GROUP), bound in turn
_STEP = None


def _local_wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd, cprog,
                addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux, S, block, valid, age, rxb, kinds,
                use_tau, gains, p, refn, refa, late, tprog, xs, hist, ints, slot, out, scratch,
                orders, bk, bx0, bxd0, bs, bv, bhas, bslot, row, est, lg,
                ext):  # pragma: no cover - compiled
    """:func:`_wait`; then, with I_FAST, a tick that is Python's ``_after_command`` of one
    tick with nothing in the block (every datagram fed), or of a catch-up of up to I_CATCH
    ticks (as Python does one: tick by tick, after the newest's command), is done here and
    the next waited for: ``OnlineLocal.step_one`` (``_STEP``, its compiled entry, on the
    twin's reference rows ``refn``, ``refa``, ``late``, ``tprog``), the estimates row (``row``,
    whose x1, x2 ``out`` is) into the file's buffer ``est``, the logger's row into ``lg``
    (:func:`log_columns`; Python takes them at a link's change, at I_LOG_CAP rows and at
    every return), the commands, ticks and counts tallied, the record made at the next
    call as ``_loop`` asks for it.  What Python would do on its own (a longer catch-up, a
    datagram it decodes, the first sample, the console, stop()) returns to it.  ``_STEP``
    is fasttick's group entry, or ``AdaptiveTwin.loop_step``'s (``ext`` its arguments):
    a step that leaves the rest of its tick to Python (T_ADAPT) returns R_ADAPT, and the
    call after Python has done it (I_RESUME) goes on from the step's bookkeeping."""
    while True:
        if I[I_PHASE] != PH_STEP:
            if I[I_LOCK] == 0:
                r = _wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd,
                          cprog, addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux)
            else:
                r = _lock_wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq,
                               cqd, cprog, addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux)
            if r != R_TICK or I[I_FAST] == 0 or I[I_N] != 0 or I[I_M] > I[I_CATCH] or \
                    (I[I_HAVE] == 0 and I[I_NEW] != 0):
                return r
            I[I_PHASE] = PH_STEP
            I[I_CHUNK_K] = I[I_K]
            if I[I_LOCK] == 0:  # (lockstep's are counted as they are sent)
                I[I_FAST_CMDS] += 1
        if len(row) and I[I_EST_N] >= est.shape[0]:
            return R_FAST  # the estimates' buffer full: Python writes it out, then the step
        k = I[I_K]
        dt = F[F_DT]
        t = F[F_EPOCH] + k * dt  # _after_command's self.epoch + k * self.dt
        if I[I_RESUME] != 0:  # Python did the rest of this tick's step
            I[I_RESUME] = 0
            code = I[I_TCODE]
        else:
            code = _STEP(t, F[F_STAMP], F[F_OFFSET], I[I_HAVE] != 0, newv, S, block, valid,
                         age, rxb, kinds, use_tau, gains, dt, p, refn, refa, late, tprog, xs,
                         hist, ints, slot, out, scratch, orders, bk, bx0, bxd0, bs, bv, bhas,
                         bslot, ext)
            if code == T_REF:
                return R_TREF
            if code & T_ADAPT:
                I[I_TCODE] = code & ~T_ADAPT
                return R_ADAPT
        if code & T_FUTURE:
            I[I_FUTURE] += 1
        if code & T_DOWN:
            I[I_DOWN_TICKS] += 1
        if code & T_WENT_DOWN:
            I[I_WENT_DOWN] += 1
        F[F_STAMP_PREV] = F[F_STAMP]  # step_one's end: the newest is the one in use
        if len(row):  # LocalNode._estimate's row: tick, t, valid, age, q_ref, the estimates
            c = I[I_CMD_I] - I[I_REF_K0]
            row[0] = k
            row[1] = t
            row[2] = 1.0 if valid[0] else 0.0
            row[3] = age[0]
            for j in range(cq.shape[1]):
                row[4 + j] = cq[c, j]
            e = I[I_EST_N]
            for j in range(len(row)):
                est[e, j] = row[j]
            I[I_EST_N] = e + 1
        if len(lg):  # LocalNode._log_one's row: valid, age, t, the block, q_ref, estimates
            g = I[I_LOG_N]
            n = cq.shape[1]
            lg[g, 0] = 1.0 if valid[0] else 0.0
            lg[g, 1] = age[0]
            lg[g, 2] = k * dt
            for j in range(len(block)):
                lg[g, 3 + j] = block[j]
            c = I[I_CMD_I] - I[I_REF_K0]
            for j in range(n):
                lg[g, 3 + 4 * n + j] = cq[c, j]
            at = 3 + 5 * n
            for a in range(out.shape[0]):
                for b in range(2):
                    for j in range(n):
                        lg[g, at] = out[a, b, 0, j]
                        at += 1
            I[I_LOG_N] = g + 1
        I[I_FAST_N] += 1
        I[I_K] = k + 1
        if I[I_K] == I[I_CHUNK_K] + I[I_M]:  # the chunk's last tick: the next waited for
            I[I_PHASE] = PH_WAIT
            if I[I_LOCK] == 0:  # (lockstep keeps no Ticker)
                I[I_REC] = 1  # Ticker.record of the chunk, at the next call's start (as _loop)
                I[I_REC_K] = I[I_CHUNK_K]
                I[I_REC_M] = I[I_M]
        if I[I_K] >= I[I_STEPS] or I[I_K] >= I[I_BACK_K] or \
                (len(row) and I[I_EST_N] == est.shape[0]) or \
                (len(lg) and (I[I_LOG_N] >= I[I_LOG_CAP] or code & T_CHANGED)):
            return R_FAST


def log_columns(n: int, methods: int) -> int:
    """The width of a logger's row the loop writes: valid, age, t, the received block (q_d,
    qd_d, eta_d, tau_d), q_ref, then each method's x1 and x2 (``n`` joints each)."""
    return 3 + 5 * n + 2 * n * methods


def _compiled(fn, name: str, names: dict):
    """``fn`` compiled under its own ``name``, with ``names`` in its globals (its sleeps
    leave a logging thread the GIL)."""
    from telerecon.local.observers import _with_globals

    return njit(cache=True, nogil=True)(_with_globals(fn, name, names))


def _plain_wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd, cprog,
                addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux):  # pragma: no cover - compiled
    """The wait of a node whose ticks are Python's: :func:`_wait` (half the arguments to
    convert of :func:`_local_wait`'s: 2 µs a call less)."""
    return _wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd, cprog,
                 addr, rxf, rxq, prefix, seen_k, seen_s, newv, aux)


#: the plain wait, named by fasttick's digest: it compiles fasttick's ``_ref_at`` in, and
#: numba's cache checks only the time stamp of this file
local_wait = _compiled(_plain_wait, f"local_wait_{DIGEST}", {})


#: the wait of a node whose observers are one compiled group, by the group's loop: each
#: named by the digest of what it compiles in (local/fasttick.py's entries)
FAST_WAIT = {loop: _compiled(_local_wait, f"local_wait_{i}_{DIGEST}", {"_STEP": step})
             for i, (loop, step) in enumerate(ONE_GROUP.items())}
_STEP_WAITS: dict = {}


def step_wait(step):
    """The wait that steps the ticks itself with another ``step`` than a group's
    (``AdaptiveTwin.loop_step``'s), named by it (its name is what it compiles in), one per
    step."""
    fn = _STEP_WAITS.get(step)
    if fn is None:
        fn = _STEP_WAITS[step] = _compiled(
            _local_wait, f"local_wait_{step.py_func.__name__}", {"_STEP": step})
    return fn


@njit(cache=True, inline="always")
def _put8(cmd, at, cmd_f):  # pragma: no cover - compiled
    """The 8 bytes of ``cmd_f[0]`` into ``cmd`` from byte ``at``."""
    b = cmd_f.view(np.uint8)
    for c in range(8):
        cmd[at + c] = b[c]


@njit(cache=True, inline="always")
def _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, cprog, addr):  # pragma: no cover - compiled
    """LocalNode._command of tick I_CMD_I (a chunk's newest): its seq, send time (the clock
    read where ``_command`` reads it), t_ref and the reference's row into the datagram
    ``cmd`` (its constant header bytes packed by Python), then sendto, whose errors are
    ignored as ``_command`` ignores them.  ``cmd_f`` is a float64[1] seen as bytes.  The
    row: ``cprog``'s reference (fasttick.ref_program) at i dt into ``cq``'s one row, or
    (``cprog`` empty) the block's row, which Python refills (R_REF) past its end."""
    i = I[I_CMD_I]
    if len(cprog):  # the reference at i dt (TickReference._fill's time) into the one row
        I[I_REF_K0] = i
        _ref_at(cprog, i * F[F_DT], cq[0], cqd[0])
    r = i - I[I_REF_K0]
    if not 0 <= r < cq.shape[0]:
        return R_REF
    n = cq.shape[1]
    cmd_f.view(np.int64)[0] = i
    _put8(cmd, 12, cmd_f)
    # t_send: the clock, or in lockstep t_ref (LocalNode._command's)
    cmd_f[0] = _now(FN, ts) if I[I_LOCK] == 0 else i * F[F_DT]
    _put8(cmd, 20, cmd_f)
    cmd_f[0] = i * F[F_DT]
    _put8(cmd, 28, cmd_f)
    for j in range(n):
        cmd_f[0] = cq[r, j]
        _put8(cmd, 36 + 8 * j, cmd_f)
        cmd_f[0] = cqd[r, j]
        _put8(cmd, 36 + 8 * (n + j), cmd_f)
    c64_6(FN[FN_SEND], I[I_FD], cmd.ctypes.data, len(cmd), 0, addr.ctypes.data, I[I_ADDRLEN])
    I[I_PHASE] = PH_WAIT
    return R_TICK


#: datagrams read into the block before Python takes them (a tick brings one or two)
ROWS = 64
#: states fed before Python takes their latencies and receive-log rows (a second's)
AUX = 1024
#: with the ticks stepped in the loop, Python takes them at its return after this many:
#: a block's sync took 190 us (p50) and up to 0.6 ms, which made a tick at 2 kHz late
#: when it came with a full block, as the tick's datagrams were read
SYNC_ROWS = AUX // 8
#: a group's arrays for a step that steps none (adaptive's: ``Waiter._adapt_args``), unread,
#: of the types an ObserverGroup's have
NO_GROUP = types.SimpleNamespace(
    kinds=np.zeros(0, np.int64), use_tau=np.zeros(0, np.bool_), gains=np.zeros((0, 1)),
    p=np.zeros(0), xs=np.zeros((0, 1, 1)), hist=np.zeros((0, 1, 1, 1)),
    ints=np.zeros((0, 1), np.int64), slot=np.zeros(0, np.int64), _scratch=np.zeros((0, 1)))


class Waiter:
    """A LocalNode's real-time run (``Node.run``'s loop) with :func:`local_wait` in place
    of Ticker.wait, drain and Ticker.due: the same inbox (each datagram's bytes and
    arrival), lateness and m, then the node's own ``_ticks`` and Ticker.record."""

    def __init__(self, node, fn: np.ndarray) -> None:
        self.node = node
        self.fn = fn
        self.I = np.zeros(I_SIZE, np.int64)
        from telerecon.local.node import CATCH_UP_BY_TICKS

        # read at each call, not compiled in: the cached machine code does not outlive it
        self.I[I_CATCH] = CATCH_UP_BY_TICKS
        self.F = np.zeros(F_SIZE)
        self.I[I_FD] = node.sock.fileno()
        self.F[F_DT] = node.dt
        # each row's byte 20 (t_send, then the payload) 8-aligned: float64 views of the rows
        # (rxf from byte 20, rxq the seq at byte 12) read what a state datagram holds
        size = ROWS * wire.MAX_DATAGRAM
        raw = aligned(size + 8, 20)
        self.rx = raw[:size].reshape(ROWS, wire.MAX_DATAGRAM)
        self.rxf = np.ndarray((ROWS, (wire.MAX_DATAGRAM - 20) // 8), "<f8", raw, 20,
                              (wire.MAX_DATAGRAM, 8))
        self.rxq = np.ndarray((ROWS, 1), "<u8", raw, 12, (wire.MAX_DATAGRAM, 8))
        self.lens = np.zeros(ROWS, np.int64)
        self.stamps = np.zeros(ROWS)
        self.ts = np.zeros(2, np.int64)
        self.ctrl = np.zeros(rt.ANC_SIZE // 8, np.int64)
        self.iov = np.array([self.rx.ctypes.data, wire.MAX_DATAGRAM], np.int64)
        self.msg = np.array([0, 0, self.iov.ctypes.data, 1, self.ctrl.ctypes.data, 0, 0],
                            np.int64)  # struct msghdr: its iov's base is each row's
        # the command datagram, its constant bytes packed here (magic ... session)
        n = node.n
        self.cmd = np.zeros(wire.size(wire.COMMAND, n), np.uint8)
        wire.HEADER.pack_into(self.cmd, 0, wire.MAGIC, wire.VERSION, wire.COMMAND, n,
                              node.session & 0xFFFFFFFF, 0, 0.0)
        self.cmd_f = np.zeros(1)
        from telerecon.channel.libc import sockaddr

        addr = sockaddr(*node.peer)
        self.addr = np.zeros(16, np.uint8) if addr is None else addr
        self.I[I_ADDRLEN] = len(self.addr)
        # the commands in the loop where they follow a pure reference (no operator) to a
        # numeric address; the reference's block: none yet (the first command fills one)
        self.I[I_CMD] = int(node._cmd_ref is not None and addr is not None)
        self.cq = self.cqd = np.zeros((0, n))
        # where the loop evaluates that reference itself (fasttick.ref_program), its one row:
        # a block's refill was a return to Python every 256 ticks (147 us, p50, at 2 kHz)
        prog = ref_program(node._cmd_ref.ref) if self.I[I_CMD] else None
        self.cprog = np.zeros(0) if prog is None else prog
        if prog is not None:
            self.cq, self.cqd = np.zeros((1, n)), np.zeros((1, n))
        # the states fed as they are read (not with clock sync: its exchanges are Python's);
        # the first 8 bytes of a state datagram of n joints, as decode checks them
        # (then a TICK's, which the lockstep wait takes)
        self.prefix = np.frombuffer(
            wire.HEADER.pack(wire.MAGIC, wire.VERSION, wire.STATE, n, 0, 0, 0.0)[:8] +
            wire.HEADER.pack(wire.MAGIC, wire.VERSION, wire.TICK, 0, 0, 0, 0.0)[:8],
            np.uint8).copy()
        self.I[I_STATE_LEN] = wire.size(wire.STATE, n)
        self.newv = np.zeros(4 + 4 * n)  # the newest sample's values (OnlineLocal._new_values)
        # each fed state's latency and receive-log row; each tick's lateness (column 4)
        self.aux = np.zeros((AUX, 5))
        self.I[I_SEEN_LIMIT] = 2 * node.online.max_age + 1024  # OnlineLocal._prune's
        self.seen_k = np.zeros((0, 2), np.int64)
        self.seen_s = np.zeros(0)
        self._grow()
        self._fast_args(node)

    def _fast_args(self, node) -> None:
        """The wait (``local_wait``, or the one that steps the ticks itself where the node's
        observers are one compiled group and Python has nothing else to do at a tick: no
        operator, no other observer) and the arrays of the step it calls."""
        on = node.online
        if on._one is None:
            on._one = on._one_tick_buffers()
        if node._row_x is not None:  # what step_one(t, node._row_x) does at its first call
            on._use_block(node._row_x)
        g, n = on._group, node.n
        self.back = max(1, round(BACK_S / node.dt))  # it returns this often at least
        self.fast_ticks = 0  # the ticks it stepped itself
        self.adapt_returns = 0  # the ticks whose step's rest was Python's (R_ADAPT)
        self._ext, self._adapt = NO_EXT, None
        plain = node.operator is None and bool(self.I[I_CMD])
        self._fast = on._entry is not None and not on._rest and plain
        if self._fast:
            self.wait = FAST_WAIT[g.kernel]
        elif plain and node.logger is None:
            self._adapt_args(on)
        if not self._fast:
            return
        est = node.estimates
        if g is None:  # (a step without a group: adaptive's, _adapt_args)
            g = NO_GROUP
        self._mid = (self.newv, self.aux, on._S, on._rx_block, on._valid, on._age,
                     on._rx["block"], g.kinds, g.use_tau, g.gains, g.p)
        # the logger's rows (LocalNode._log_fast takes them)
        self.lg = (np.zeros((LOG_ROWS, log_columns(n, len(on.methods))))
                   if node.logger is not None else np.zeros((0, 1)))
        self._tail = (g.xs, g.hist, g.ints, g.slot, on._xblock, g._scratch, *on._base,
                      node._row if est is not None else np.zeros(0),
                      est.buf if est is not None else np.zeros((0, 1)), self.lg)

    def _adapt_args(self, on) -> None:
        """Where adaptive is the one observer stepped (the twin beside it served by it, no
        group) and its tick can be compiled (``AdaptiveTwin.loop_step``), the wait that
        steps it: the ticks stepped in the loop as a group's are, with adaptive's step.
        Not with a logger: the loop's logger rows carry no parameters (adaptive's are
        logged), so its ticks stay Python's there."""
        from telerecon.local.adaptive import AdaptiveTwin

        if on._group is not None or len(on._rest) != 1:
            return
        m, ad = on._rest[0]
        if type(ad) is not AdaptiveTwin or not {m, *on._served} >= set(on.methods) or \
                set(on._served.values()) - {m}:
            return
        c = on._one
        serve = next(((c.x1[s], c.x2[s]) for s, by in on._served.items()), None)
        got = ad.loop_step(on._rx, c.x1[m], c.x2[m], serve, on.dt)
        if got is None:
            return
        step, self._ext = got
        self._adapt, self._fast = ad, True
        self.wait = step_wait(step)

    @classmethod
    def make(cls, node) -> Waiter | None:
        """The node's Waiter, or None where it cannot run (not Linux, libc not found)."""
        if not sys.platform.startswith("linux"):
            return None
        fn = [libc_address(name) for name in LIBC]
        return None if None in fn else cls(node, np.array(fn, np.int64))

    def warm(self) -> None:
        """Load the machine code: a wait for a tick already past with the socket empty
        would read what came, so this one waits on no steps (I_N stays 0)."""
        I = self.I
        I[I_PHASE], I[I_K], I[I_STEPS] = PH_WAIT, 0, 0
        self.F[F_EPOCH] = -1.0
        fd = I[I_FD]
        I[I_FD] = -1  # recvmsg fails at once: nothing read
        cmd, I[I_CMD] = I[I_CMD], 0
        self._call()
        I[I_FD], I[I_CMD] = fd, cmd
        # the duplicate record's insertion as _start_feed calls it (a node fed before run)
        seen_add(np.zeros((2, 2), np.int64), np.zeros(2), np.uint64(0), np.uint64(0), 0.0)

    def _call(self) -> int:
        if not self._fast:
            return local_wait(self.fn, self.I, self.F, self.ts, self.iov, self.msg, self.ctrl,
                              self.rx, self.lens, self.stamps, self.cmd, self.cmd_f, self.cq,
                              self.cqd, self.cprog, self.addr, self.rxf, self.rxq, self.prefix,
                              self.seen_k, self.seen_s, self.newv, self.aux)
        on = self.node.online
        return self.wait(self.fn, self.I, self.F, self.ts, self.iov, self.msg, self.ctrl,
                         self.rx, self.lens, self.stamps, self.cmd, self.cmd_f, self.cq,
                         self.cqd, self.cprog, self.addr, self.rxf, self.rxq, self.prefix,
                         self.seen_k, self.seen_s, *self._mid, on._refn, on._refa, on._late,
                         on._tprog, *self._tail, self._ext)

    def _fast_sync(self) -> None:
        """What the ticks stepped in the loop did, done to the node and its OnlineLocal
        as their Python ticks do it (the commands and ticks counted, the link's counts and
        state, the newest stamp as the one in use, the estimates' rows), then the console's
        poll of the last of them.  (``node._q_ref`` is left: only a Python tick reads it,
        after setting it.)"""
        node, on, I, F = self.node, self.node.online, self.I, self.F
        m = int(I[I_FAST_N])
        I[I_FAST_N] = 0
        self.fast_ticks += m
        node.commands_sent += int(I[I_FAST_CMDS])  # one a chunk: a catch-up sends one
        I[I_FAST_CMDS] = 0
        on.tick += m
        on._counted(int(I[I_FUTURE]), int(I[I_DOWN_TICKS]), int(I[I_WENT_DOWN]))
        I[I_FUTURE] = I[I_DOWN_TICKS] = I[I_WENT_DOWN] = 0
        on._stamp, on._stamp_prev_tick = float(F[F_STAMP]), float(F[F_STAMP_PREV])
        est = node.estimates
        if est is not None:
            est.n = int(I[I_EST_N])
            if est.n == len(est.buf):
                est.flush()
        k = int(I[I_K]) - 1  # the last tick stepped
        I[I_BACK_K] = self._back_at(k + 1)
        if node.logger is not None:
            node._log_fast(self.lg, int(I[I_LOG_N]), k)
            I[I_LOG_N] = 0
        self._room()
        if I[I_AUX_N] >= SYNC_ROWS or I[I_LATE_N] >= SYNC_ROWS:
            self.sync()  # here, after a tick: a full block was a sync before one (R_FULL)
        if m and node.console is not None:  # (a lockstep tick's time is k dt)
            t = (0.0 if node.lockstep else node.epoch) + k * node.dt
            node._poll_console(on._one, t, k)

    def _adapt_rest(self) -> None:
        """The rest of the tick the loop's step left to Python (R_ADAPT), done; the loop
        goes on from there at the next call."""
        self._adapt.loop_finish()
        self.I[I_RESUME] = 1
        self.adapt_returns += 1

    def _back_at(self, k: int) -> int:
        """The tick after which the loop returns, ``k`` the next it steps: ``back`` ticks on,
        or in lockstep with a console, sooner where its next poll is due (the Python loop
        polls at every tick on its simulated time, k dt: the poll at the same tick reads
        the same status)."""
        back = k + self.back
        node = self.node
        if node.lockstep and node.console is not None:
            due, dt = node.console.next_poll, node.dt
            j = k if due == -np.inf else max(k, math.ceil(due / dt))
            while j > k and (j - 1) * dt >= due:
                j -= 1
            while j * dt < due:
                j += 1
            back = min(back, j + 1)
        return back

    def _room(self) -> None:
        """Where the loop writes its next estimates row and how many logger rows it may
        write, as Python left the file's buffer and the logger's block."""
        node = self.node
        if node.estimates is not None:
            self.I[I_EST_N] = node.estimates.n
        self.I[I_LOG_CAP] = LOG_ROWS - node._log_rows

    def _grow(self) -> None:
        """The duplicate record at most half full with a block's more (a call feeds AUX
        states at most before Python takes them): a table twice as large if it is not."""
        I = self.I
        need = 2 * (max(int(I[I_SEEN_LIMIT]), int(I[I_SEEN_N])) + 2 * AUX)
        if len(self.seen_s) >= need:
            return
        cap = 1 << (need - 1).bit_length()
        old_k, old_s = self.seen_k, self.seen_s
        self.seen_k, self.seen_s = np.zeros((cap, 2), np.int64), np.zeros(cap)
        I[I_SEEN_N] = seen_keep(self.seen_k, self.seen_s, old_k, old_s, -np.inf)

    def _take(self, inbox: list) -> None:
        """The block's datagrams into the inbox, as drain gives them (with I_FEED, those
        _feed_state did not take), and the newest sample's stamp where a newer came (what
        the tick's step reads; the rest of what it did waits for :meth:`sync`)."""
        rx, lens, st = self.rx, self.lens, self.stamps
        I = self.I
        for j in range(int(I[I_N])):
            inbox.append((rx[j, :lens[j]].tobytes(), float(st[j])))
        I[I_N] = 0
        if I[I_NEW]:
            I[I_NEW] = 0
            on = self.node.online
            if on._new is None:  # the first: its header now, the later ones' at the sync
                on._new, on._new_values = self._newest(), self.newv
                I[I_HAVE] = 1
            on._stamp = float(self.F[F_STAMP])
        if I[I_AUX_N] == AUX or I[I_LATE_N] == AUX:
            self.sync()

    def _newest(self) -> tuple[int, int, float]:
        """The newest sample's (session, seq, t_send): OnlineLocal._new."""
        I = self.I
        return (int(I[I_NEW_SESSION]), int(I[I_NEW_SEQ]) & 0xFFFF_FFFF_FFFF_FFFF,
                float(self.F[F_NEW_TSEND]))

    def sync(self) -> None:
        """What the loop did since the last sync, done to the node as Python does it:
        Ticker.record's counts and lateness; _feed_state's latencies, receive-log rows,
        counts and the newest's header.  Before anything reads them (the console's status,
        the run's end) and when ``aux`` is full."""
        node, on, I = self.node, self.node.online, self.I
        n = int(I[I_LATE_N])
        if n:  # Ticker.record's, as it adds them
            st = node.ticks
            st.ticks += int(I[I_TICKS])
            st.deadline_misses += int(I[I_MISSES])
            buf = st.lateness.buffer()
            buf.frombytes(self.aux[:n, 4].tobytes())
            if len(buf) >= st.lateness.PENDING:
                st.lateness.settle()
            I[I_TICKS] = I[I_MISSES] = I[I_LATE_N] = 0
        if not I[I_FEED]:
            return
        g = int(I[I_AUX_N])
        I[I_AUX_N] = 0
        aux = self.aux[:g]
        if not node.lockstep:  # (a lockstep sample's latency means nothing: _feed's)
            lat = node.latency
            buf = lat.buffer()
            buf.frombytes(aux[:, 0].tobytes())  # binned alike in any grouping
            if len(buf) >= lat.PENDING:
                lat.settle()
        if node.rx_log is not None:
            node.rx_log.add_rows(aux[:, 1:4])
        d, p, dl, r, pr = I[I_DATAGRAMS:I_PROBES + 1].tolist()
        I[I_DATAGRAMS:I_PROBES + 1] = 0
        st = on.stats
        st.datagrams += d
        st.packets += p
        st.delivered += dl
        st.reordered += r
        node.probes += pr
        if on._new is not None:
            on._new = self._newest()
        if 2 * (int(I[I_SEEN_N]) + 2 * AUX) > len(self.seen_s):
            self._grow()

    def _start_feed(self) -> None:
        """Before tick 0: whether the states are fed as they are read, and the state of
        the node's OnlineLocal that _feed_state goes on from."""
        node, on, I, F = self.node, self.node.online, self.I, self.F
        I[I_FEED] = int(node.sync is None and on.offset is not None)
        if not I[I_FEED]:
            return
        F[F_OFFSET] = on.offset
        # (in lockstep no state is a probe's reply: _feed's)
        F[F_PROBE_BEFORE] = -np.inf if node.lockstep else node.epoch - node.dt / 2
        F[F_STAMP], F[F_STAMP_PREV] = on._stamp, on._stamp_prev_tick
        F[F_HORIZON] = (on.max_age + 512) * on.dt
        if on._new is not None:
            self.newv[:] = on._new_values
            on._new_values = self.newv
        for (session, seq), stamp in on._seen.items():
            I[I_SEEN_N] += seen_add(self.seen_k, self.seen_s, np.uint64(session),
                                    np.uint64(seq), stamp)
            self._grow()
        on._seen = {}  # the record is the table's from here on

    def run(self, steps: int, stop) -> None:
        node, I, F = self.node, self.I, self.F
        ticker = node._start_ticks(stop)
        F[F_EPOCH] = node.epoch
        self._start_feed()
        I[I_STEPS], I[I_PHASE] = steps, PH_WAIT
        # the ticks stepped in the loop: where the states are fed there (an offset known)
        I[I_FAST] = int(self._fast and I[I_FEED])
        I[I_HAVE] = int(node.online._new is not None)
        I[I_BACK_K] = self.back
        self._room()
        try:
            self._loop(steps, stop)
        finally:
            if I[I_REC]:  # the last chunk's record, where the Python loop makes it
                I[I_REC] = 0
                ticker.record(int(I[I_REC_K]), float(F[F_LATE]), int(I[I_REC_M]))
            elif I[I_PHASE] == PH_STEP and I[I_K] > I[I_CHUNK_K]:
                # stopped within a catch-up it stepped (Python's ends its chunk first):
                # the ticks it did are the ones counted
                ticker.record(int(I[I_CHUNK_K]), float(F[F_LATE]), int(I[I_K] - I[I_CHUNK_K]))
            self.sync()

    @property
    def can_lockstep(self) -> bool:
        """Whether :meth:`run_lockstep` can run the node's lockstep: its observers one
        compiled group (the loop steps them), its commands a reference the loop evaluates
        (``cprog``), no clock sync (its offset 0: the states fed in the loop)."""
        node = self.node
        return (self._fast and len(self.cprog) > 0 and node.sync is None and
                node.online.offset is not None)

    def run_lockstep(self, steps: int, stop) -> None:
        """``LocalNode._run_lockstep`` with :func:`_lock_wait` and the loop's step: the
        same commands, feeds and ticks, with the same numbers.  Python takes over a tick
        the loop does not (a datagram it decodes first); a sample's latency and a clock
        probe mean nothing in lockstep and are not counted, as there."""
        from telerecon.channel.relay import LOCKSTEP_WINDOW
        from telerecon.local.node import LOCKSTEP_TIMEOUT_S

        node, on, I, F = self.node, self.node.online, self.I, self.F
        F[F_EPOCH] = 0.0  # a lockstep tick's time is k dt
        self._start_feed()
        I[I_LOCK], I[I_AHEAD], I[I_SENT] = 1, LOCKSTEP_WINDOW, 0
        I[I_STEPS], I[I_PHASE], I[I_K] = steps, PH_WAIT, 0
        I[I_FAST] = 1
        I[I_HAVE] = int(on._new is not None)
        I[I_BACK_K] = self._back_at(0)
        self._room()
        sh = rt.monotonic_shift_ns
        inbox: list = []
        k, t0 = 0, time.monotonic()
        try:
            while k < steps and not stop():
                I[I_SHIFT], F[F_SHIFT_NEXT] = sh.value, sh.next
                why = self._call()
                m = int(I[I_FAST_N])
                if why == R_FAST or m or I[I_FAST_CMDS]:
                    # the ticks counted as the Python loop has them at its console's poll of
                    # the last (its own not yet), then that one
                    node.ticks.ticks += max(m - 1, 0)
                    self._fast_sync()  # (the commands sent counted there too)
                    node.ticks.ticks += min(m, 1)
                if I[I_K] > k:
                    k, t0 = int(I[I_K]), time.monotonic()
                if why == R_TREF:
                    on._refill()
                elif why == R_ADAPT:
                    self._adapt_rest()
                elif why == R_SHIFT:
                    sh()
                elif why == R_FULL:
                    self._feed_block(inbox)
                elif why == R_IDLE and time.monotonic() - t0 > LOCKSTEP_TIMEOUT_S:
                    raise rt.LiveError(f"lockstep: no TICK for step {k} from the link in "
                                       f"{LOCKSTEP_TIMEOUT_S:g} s")
                elif why == R_TICK:  # a tick for Python: the block's datagrams fed first
                    self._feed_block(inbox)
                    node._q_ref = self.cq[0]
                    node._estimate(k, float(k * node.dt))
                    node.ticks.ticks += 1
                    k = k + 1
                    I[I_K], I[I_PHASE] = k, PH_WAIT
                    I[I_BACK_K] = self._back_at(k)
                    self._room()
                    t0 = time.monotonic()
        finally:
            self.sync()

    def _feed_block(self, inbox: list) -> None:
        """The block's datagrams the loop left (neither a well-formed STATE nor a TICK) to
        the node's ``_feed``, which counts each by its reason."""
        self._take(inbox)
        for data, t4 in inbox:
            self.node._feed(data, t4)
        inbox.clear()

    def _loop(self, steps: int, stop) -> None:
        node, I, F = self.node, self.I, self.F
        sh = rt.monotonic_shift_ns
        k = 0
        inbox: list = []
        while k < steps and not stop():
            I[I_K] = k
            while True:
                I[I_SHIFT], F[F_SHIFT_NEXT] = sh.value, sh.next
                why = self._call()
                if why == R_FAST or I[I_FAST_N]:  # ticks stepped in the loop: the node told
                    self._fast_sync()
                    k = int(I[I_K])
                if why == R_TICK or why == R_FAST:
                    break
                if why == R_TREF:  # the twin's reference blocks, then the step again
                    node.online._refill()
                elif why == R_ADAPT:
                    self._adapt_rest()
                elif why == R_REF:  # the reference's next block, evaluated as _command does
                    ref = node._cmd_ref
                    ref.at(int(I[I_CMD_I]))
                    k0, self.cq, self.cqd = ref._blocks[None]
                    I[I_REF_K0] = k0
                elif why == R_SHIFT:
                    sh()
                elif why == R_FULL:
                    self._take(inbox)
                elif stop():
                    break
                elif why == R_SLEEP:
                    time.sleep(MAX_SLEEP_S)
            if why == R_FAST:
                continue
            if why != R_TICK or stop():  # stopped while waiting, or as Node.run looks
                break
            self._take(inbox)
            m = int(I[I_M])
            if I[I_CMD]:  # sent: _command's bookkeeping
                node.commands_sent += 1
                node._q_ref = self.cq[int(I[I_CMD_I] - I[I_REF_K0])]
                go_on = node._after_command(k, m, inbox)
            else:
                go_on = node._ticks(k, m, inbox)
            inbox.clear()
            self._room()
            I[I_REC], I[I_REC_K], I[I_REC_M] = 1, k, m  # Ticker.record, at the next call
            k += m
            if not go_on:
                break
