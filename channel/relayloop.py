"""The link's real-time relay loop compiled (``telerecon link``; :class:`RelayLoop`).

:meth:`telerecon.channel.relay.Relay.run` runs it where it can, with the Python loop there as
the fallback and the reference (tests/test_relay_loop.py).  A module of its own: a lockstep
link (and anything that imports the relay) does not load numba for it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.channel.libc import (
    EINTR,
    MONOTONIC,
    POLLIN,
    aligned,
    c32_4,
    c64_6,
    kernel_stamp,
    monotonic,
    recv_one,
    sockaddr,
)
from telerecon.jit import njit

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.channel.relay import Relay


#: libc's functions in the loop's FN
_LIBC = ("clock_gettime", "clock_nanosleep", "recvmsg", "sendto", "ppoll", "__errno_location")
_FN_CLOCK, _FN_SLEEP, _FN_RECV, _FN_SEND, _FN_POLL, _FN_ERRNO = range(6)
#: per direction, its integers DI[d] and floats DF[d]
(_FD, _SIZE, _PERIOD, _WAITED, _FIFO, _ADDRLEN, _RECEIVED, _RATE_DROPPED, _FORWARDED, _SENT,
 _LOST, _DUP, _FPOS, _FLEN, _ORDER, _HEAP_N, _FREE_N, _LATE_N, _LOG_N, _HAS_LOG) = range(20)
_NEXT, _LAST_RELEASE = range(2)
#: the loop's integers I and floats F
_HELD, _HELD_DIR, _HELD_SEQ, _RX_LEN, _DRAIN, _SHIFT, _POLLED = range(7)
_END, _EVERY, _CAP, _POLLED_AT, _SHIFT_NEXT, _RX_T, _YIELD_S = range(7)
#: a datagram held between calls: none; read, its stamp waiting for a new shift; handed to
#: Python (wire.decode); taken by Python, its seq in I[_HELD_SEQ]
_H_NONE, _H_STAMP, _H_VERDICT, _H_TAKEN = range(4)
#: why the loop returned: --duration is over; a moment for Python (stop, a signal); a
#: datagram for wire.decode; a fates block used up or the store full; a shift reading due;
#: the lateness buffer or a packet log block full
_R_DONE, _R_YIELD, _R_DATAGRAM, _R_NEED, _R_SHIFT, _R_FLUSH = range(6)


@njit(cache=True, inline="always")
def _push(hdue, hord, hslot, d, n, due, order, slot):  # pragma: no cover - compiled
    """heapq.heappush of (due, order) -> slot onto direction d's heap of n entries."""
    i = n
    while i > 0:
        p = (i - 1) // 2
        if hdue[d, p] < due or (hdue[d, p] == due and hord[d, p] < order):
            break
        hdue[d, i], hord[d, i], hslot[d, i] = hdue[d, p], hord[d, p], hslot[d, p]
        i = p
    hdue[d, i], hord[d, i], hslot[d, i] = due, order, slot


@njit(cache=True, inline="always")
def _pop(hdue, hord, hslot, d, n):  # pragma: no cover - compiled
    """heapq.heappop of direction d's heap of n entries: the slot of the earliest."""
    top = hslot[d, 0]
    n -= 1
    due, order, slot = hdue[d, n], hord[d, n], hslot[d, n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and (hdue[d, c + 1] < hdue[d, c] or (
                hdue[d, c + 1] == hdue[d, c] and hord[d, c + 1] < hord[d, c])):
            c += 1
        if due < hdue[d, c] or (due == hdue[d, c] and order < hord[d, c]):
            break
        hdue[d, i], hord[d, i], hslot[d, i] = hdue[d, c], hord[d, c], hslot[d, c]
        i = c
    hdue[d, i], hord[d, i], hslot[d, i] = due, order, slot
    return top


@njit(cache=True, inline="always")
def _admit(DI, DF, d, seq, t_in, t_send, rx, store, sseq, stsend, sdelay, hdue, hord, hslot,
           free, fc, f1, f2):  # pragma: no cover - compiled
    """Direction.admit of a datagram taken (in rx, its seq): rate, fates, queued copies."""
    DI[d, _RECEIVED] += 1
    if DI[d, _PERIOD] > 1 and seq % np.uint64(DI[d, _PERIOD]) != 0:
        DI[d, _RATE_DROPPED] += 1
        return
    DI[d, _SENT] += 1  # LinkFates.delays_one
    i = DI[d, _FPOS]
    DI[d, _FPOS] = i + 1
    c = fc[d, i]
    if c != 1:
        if c == 0:
            DI[d, _LOST] += 1
            return
        DI[d, _DUP] += 1
    size = DI[d, _SIZE]
    for j in range(c):
        delay = f1[d, i] if j == 0 else f2[d, i]
        due = t_in + delay
        if DI[d, _FIFO] != 0:  # never before a copy that came in earlier
            if due < DF[d, _LAST_RELEASE]:
                due = DF[d, _LAST_RELEASE]
            DF[d, _LAST_RELEASE] = due
        DI[d, _ORDER] += 1
        DI[d, _FREE_N] -= 1
        slot = free[d, DI[d, _FREE_N]]
        for b in range(size):
            store[d, slot, b] = rx[b]
        sseq[d, slot], stsend[d, slot], sdelay[d, slot] = seq, t_send, delay
        _push(hdue, hord, hslot, d, DI[d, _HEAP_N], due, DI[d, _ORDER], slot)
        DI[d, _HEAP_N] += 1
    DF[d, _NEXT] = hdue[d, 0]


@njit(cache=True, inline="always")
def _ours(DI, d, rx, prefix, length):  # pragma: no cover - compiled
    """Direction.admit's check: this direction's length and first 8 bytes, and no float64
    whose high byte is 0x7f or 0xff (no NaN or inf; a huge finite one goes to Python)."""
    size = DI[d, _SIZE]
    if length != size:
        return False
    for b in range(8):
        if rx[b] != prefix[d, b]:
            return False
    for b in range(27, size, 8):
        if rx[b] == 0x7F or rx[b] == 0xFF:
            return False
    return True


@njit(cache=True, inline="always")
def _release(FN, DI, DF, d, now, ts, store, sseq, stsend, sdelay, hdue, hord, hslot, free,
             addr, L, log_up, log_down):  # pragma: no cover - compiled
    """Direction.release: send every copy due by ``now``; False when the lateness buffer
    or the packet log's block filled first (the rest on the next call)."""
    log = log_up if d == 0 else log_down
    ok = True
    while DI[d, _HEAP_N] > 0 and hdue[d, 0] <= now:
        if DI[d, _LATE_N] >= L.shape[1] or (DI[d, _HAS_LOG] != 0
                                             and DI[d, _LOG_N] >= log.shape[0]):
            ok = False
            break
        due = hdue[d, 0]
        slot = _pop(hdue, hord, hslot, d, DI[d, _HEAP_N])
        DI[d, _HEAP_N] -= 1
        c64_6(FN[_FN_SEND], DI[d, _FD], store[d, slot].ctypes.data, DI[d, _SIZE], 0,
              addr[d].ctypes.data, DI[d, _ADDRLEN])  # a peer not there: not an error
        now = monotonic(FN[_FN_CLOCK], ts)
        L[d, DI[d, _LATE_N]] = now - due
        DI[d, _LATE_N] += 1
        if DI[d, _HAS_LOG] != 0:
            r = DI[d, _LOG_N]
            log[r, 0], log[r, 1], log[r, 2], log[r, 3] = \
                float(sseq[d, slot]), stsend[d, slot], sdelay[d, slot], now
            DI[d, _LOG_N] = r + 1
        free[d, DI[d, _FREE_N]] = slot
        DI[d, _FREE_N] += 1
        DI[d, _FORWARDED] += 1
    DF[d, _NEXT] = hdue[d, 0] if DI[d, _HEAP_N] > 0 else np.inf
    return ok


@njit(cache=True, nogil=True)  # its waits leave the GIL
def relay_loop(FN, I, F, DI, DF, ts, msg, ctrl, rx, rxf, rxq, prefix, pfd, store, sseq,
               stsend, sdelay, hdue, hord, hslot, free, fc, f1, f2, addr, L, log_up,
               log_down):  # pragma: no cover - compiled
    """Relay.run's real-time loop in one call, for as long as Python need not act: wait
    (ppoll, or a sleep) until a waited direction's datagram comes or a queued copy is due,
    read the polled directions every F[_EVERY], queue each datagram's copies on its
    kernel arrival stamp with the fates Python drew, send those due.  Returns why it
    stopped (_R_*); the state in I, F, DI, DF and the queues goes on where it was."""
    t_enter = monotonic(FN[_FN_CLOCK], ts)
    while True:
        if I[_HELD] == _H_STAMP or I[_HELD] == _H_TAKEN:
            d = I[_HELD_DIR]
            if I[_HELD] == _H_STAMP:
                r = _stamped(FN, I, F, ts, msg, ctrl)
                if r < 0:
                    return _R_SHIFT
                if not _ours(DI, d, rx, prefix, I[_RX_LEN]):
                    I[_HELD] = _H_VERDICT
                    return _R_DATAGRAM
                seq = rxq[0]
            else:
                seq = np.uint64(I[_HELD_SEQ])
            I[_HELD] = _H_NONE
            _admit(DI, DF, d, seq, F[_RX_T], rxf[0], rx, store, sseq, stsend, sdelay, hdue,
                   hord, hslot, free, fc, f1, f2)
        I[_HELD] = _H_NONE
        now = monotonic(FN[_FN_CLOCK], ts)
        if now >= F[_END]:
            return _R_DONE
        if now - t_enter > F[_YIELD_S]:
            return _R_YIELD  # Python looks at stop() and runs its signal handlers
        for d in range(2):
            if DI[d, _FPOS] >= DI[d, _FLEN] or DI[d, _FREE_N] < 2:
                return _R_NEED
        if I[_DRAIN] == 0:
            nxt = min(DF[0, _NEXT], DF[1, _NEXT])
            timeout = min(max(nxt - now, 0.0), F[_CAP])
            tns = np.int64(timeout * 1e9)
            ts[0], ts[1] = tns // 1_000_000_000, tns % 1_000_000_000
            nw = 0
            for d in range(2):
                if DI[d, _WAITED] != 0:
                    pfd[nw] = DI[d, _FD] | (POLLIN << 32)
                    nw += 1
            if nw > 0:
                if c32_4(FN[_FN_POLL], pfd.ctypes.data, nw, ts.ctypes.data, 0) < 0:
                    return _R_YIELD  # a signal
                w = 0
                for d in range(2):
                    if DI[d, _WAITED] == 0:
                        continue
                    ready = (pfd[w] >> 48) & POLLIN
                    w += 1
                    if ready == 0:
                        continue
                    r = _read_if_room(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix,
                                      store, sseq, stsend, sdelay, hdue, hord, hslot, free, fc,
                                      f1, f2)
                    if r > 0:
                        return r
            elif tns > 0:
                if c32_4(FN[_FN_SLEEP], MONOTONIC, 0, ts.ctypes.data, 0) == EINTR:
                    return _R_YIELD
            now = monotonic(FN[_FN_CLOCK], ts)
            if I[_POLLED] != 0 and now - F[_POLLED_AT] >= F[_EVERY]:
                F[_POLLED_AT] = now
                I[_DRAIN] = 1
        if I[_DRAIN] != 0:
            for d in range(2):
                if DI[d, _WAITED] != 0:
                    continue
                while True:
                    r = _read_if_room(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix,
                                      store, sseq, stsend, sdelay, hdue, hord, hslot, free, fc,
                                      f1, f2)
                    if r > 0:
                        return r
                    if r < 0:
                        break
            I[_DRAIN] = 0
            now = monotonic(FN[_FN_CLOCK], ts)
        for d in range(2):
            if DF[d, _NEXT] <= now and not _release(FN, DI, DF, d, now, ts, store, sseq,
                                                    stsend, sdelay, hdue, hord, hslot, free,
                                                    addr, L, log_up, log_down):
                return _R_FLUSH


@njit(cache=True, inline="always")
def _stamped(FN, I, F, ts, msg, ctrl):  # pragma: no cover - compiled
    """The held datagram's arrival into F[_RX_T] (realtime.arrival); -1 when the shift
    needs a new reading first."""
    ns = kernel_stamp(msg, ctrl)
    now = monotonic(FN[_FN_CLOCK], ts)
    if ns < 0:
        F[_RX_T] = now
        return 0
    if now >= F[_SHIFT_NEXT]:
        return -1
    F[_RX_T] = float(ns + I[_SHIFT]) * 1e-9
    return 0


@njit(cache=True, inline="always")
def _read_if_room(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix, store, sseq, stsend,
                  sdelay, hdue, hord, hslot, free, fc, f1, f2):  # pragma: no cover - compiled
    """_read, or _R_NEED first when direction d's fates or free slots may not cover one
    more datagram's copies (Python draws and grows them)."""
    if DI[d, _FPOS] >= DI[d, _FLEN] or DI[d, _FREE_N] < 2:
        return _R_NEED
    return _read(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix, store, sseq, stsend,
                 sdelay, hdue, hord, hslot, free, fc, f1, f2)


@njit(cache=True, inline="always")
def _read(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix, store, sseq, stsend, sdelay,
          hdue, hord, hslot, free, fc, f1, f2):  # pragma: no cover - compiled
    """One datagram of direction d read and admitted: 0; -1 when none waited; or the
    _R_* to return with it held."""
    r = recv_one(FN[_FN_RECV], FN[_FN_ERRNO], DI[d, _FD], msg, len(ctrl))
    if r < 0:
        return -1
    I[_RX_LEN], I[_HELD_DIR], I[_HELD] = r, d, _H_STAMP
    if _stamped(FN, I, F, ts, msg, ctrl) < 0:
        return _R_SHIFT
    if not _ours(DI, d, rx, prefix, r):
        I[_HELD] = _H_VERDICT
        return _R_DATAGRAM
    I[_HELD] = _H_NONE
    _admit(DI, DF, d, rxq[0], F[_RX_T], rxf[0], rx, store, sseq, stsend, sdelay, hdue,
           hord, hslot, free, fc, f1, f2)
    return 0


class RelayLoop:
    """Relay.run's real-time loop in compiled calls (:func:`relay_loop`): the queued copies
    in its arrays (a heap a direction, FIFO or not, keyed as Direction's), the fates drawn
    by Python a block at a time (:meth:`LinkFates.draw_arrays`), the counters copied to
    each Direction after every call.  Between calls Python decodes what the loop could not
    take (:func:`wire.decode`, counted by reason), draws the next fates, grows the queue,
    takes a new clock shift reading, moves the lateness and the packet log into their
    histogram and file, and looks at ``stop()`` (every 0.1 s at least)."""

    SLOTS = 2048  #: copies queued per direction to start with (doubled when full)

    @classmethod
    def make(cls, relay: Relay, waited: list, every: float, cap: float,
             end: float) -> RelayLoop | None:
        """The loop, or None where it cannot run (not Linux, a libc function or a target's
        address form not found, a delay that varies in time: its per-packet ``sin``)."""
        import sys

        from telerecon.channel.libc import libc_address

        dirs = (relay.up, relay.down)
        if not sys.platform.startswith("linux") or any(d.fates._varies for d in dirs):
            return None
        fn = [libc_address(name) for name in _LIBC]
        addrs = [sockaddr(*d.target) for d in dirs]
        if None in fn or any(a is None for a in addrs):
            return None
        return cls(relay, np.array(fn, np.int64), addrs, waited, every, cap, end)

    def __init__(self, relay: Relay, fn: np.ndarray, addrs: list, waited: list, every: float,
                 cap: float, end: float) -> None:
        from telerecon.channel.packets import BLOCK

        self.dirs = dirs = (relay.up, relay.down)
        self.I, self.F = np.zeros(7, np.int64), np.zeros(7)
        self.DI, self.DF = np.zeros((2, 20), np.int64), np.zeros((2, 2))
        I, F, DI, DF = self.I, self.F, self.DI, self.DF
        for i, d in enumerate(dirs):
            DI[i, _FD], DI[i, _SIZE], DI[i, _PERIOD] = d.sock.fileno(), d.size, d.period
            DI[i, _WAITED], DI[i, _FIFO] = d in waited, d.fifo
            DI[i, _ADDRLEN], DI[i, _HAS_LOG] = len(addrs[i]), d.log is not None
            DF[i, _NEXT], DF[i, _LAST_RELEASE] = math.inf, d.last_release
            st = d.fates.stats
            DI[i, _RECEIVED], DI[i, _RATE_DROPPED], DI[i, _FORWARDED] = (
                d.received, d.rate_dropped, d.forwarded)
            DI[i, _SENT], DI[i, _LOST], DI[i, _DUP] = st.sent, st.lost, st.duplicated
            DI[i, _ORDER] = d.order
        F[_END], F[_EVERY], F[_CAP], F[_POLLED_AT], F[_YIELD_S] = end, every, cap, -math.inf, 0.1
        I[_POLLED] = any(d not in waited for d in dirs)
        self.rx = aligned(wire.MAX_DATAGRAM + 4, 20)
        self.ctrl = np.zeros(8, np.int64)  # rt.ANC_SIZE bytes
        self.iov = np.array([self.rx.ctypes.data, wire.MAX_DATAGRAM], np.int64)
        self.msg = np.array([0, 0, self.iov.ctypes.data, 1, self.ctrl.ctypes.data, 0, 0],
                            np.int64)
        prefix = np.array([np.frombuffer(d.prefix, np.uint8) for d in dirs])
        self.fc, self.f1, self.f2 = (np.zeros((2, BLOCK), np.int64), np.zeros((2, BLOCK)),
                                     np.zeros((2, BLOCK)))
        self.L = np.zeros((2, 1024))
        no = np.zeros((1, 4))
        self._head = [fn, I, F, DI, DF, np.zeros(2, np.int64), self.msg, self.ctrl, self.rx,
                      self.rx[20:].view("<f8"), self.rx[12:20].view("<u8"), prefix,
                      np.zeros(2, np.int64)]
        rows = np.zeros((2, 28), np.uint8)  # a sockaddr_in in the first 16 bytes of its row
        for i, a in enumerate(addrs):
            rows[i, :len(a)] = a
        self._tail = [self.fc, self.f1, self.f2, rows, self.L,
                      no if dirs[0].log is None else dirs[0].log.buf,
                      no if dirs[1].log is None else dirs[1].log.buf]
        self.size = max(d.size for d in dirs)
        self.q = self._queues(0)

    def _queues(self, slots: int) -> list:
        """The queue arrays for ``slots`` copies a direction (first ``SLOTS``, then twice as
        many), what was queued kept: store, seq, t_send, delay; heap due, order, slot;
        the free slots."""
        new = slots * 2 if slots else self.SLOTS
        q = [np.zeros((2, new, self.size), np.uint8), np.zeros((2, new), np.uint64),
             np.zeros((2, new)), np.zeros((2, new)), np.zeros((2, new)),
             np.zeros((2, new), np.int64), np.zeros((2, new), np.int64),
             np.zeros((2, new), np.int64)]
        if slots:
            for a, b in zip(q[:7], self.q[:7], strict=True):
                a[:, :slots] = b
        for d in range(2):
            had = int(self.DI[d, _FREE_N])
            if slots:
                q[7][d, :had] = self.q[7][d, :had]
            q[7][d, had:had + new - slots] = np.arange(new - 1, slots - 1, -1)
            self.DI[d, _FREE_N] = had + new - slots
        return q

    def run(self, stop) -> None:
        sh = rt.monotonic_shift_ns
        I, F = self.I, self.F
        while not stop():
            I[_SHIFT], F[_SHIFT_NEXT] = sh.value, sh.next
            why = relay_loop(*self._head, *self.q, *self._tail)
            self._out()
            if why == _R_DONE:
                break
            if why == _R_DATAGRAM:
                d = self.dirs[I[_HELD_DIR]]
                p = wire.decode(bytes(self.rx[:I[_RX_LEN]]), d.n, (d.kind,))
                if isinstance(p, str):
                    d.malformed[p] += 1
                    I[_HELD] = _H_NONE
                else:  # well-formed with a huge finite value: taken
                    I[_HELD], I[_HELD_SEQ] = _H_TAKEN, np.uint64(p.seq).view(np.int64)
            elif why == _R_NEED:
                self._need()
            elif why == _R_SHIFT:
                sh()

    def _need(self) -> None:
        DI = self.DI
        for i, d in enumerate(self.dirs):
            if DI[i, _FPOS] >= DI[i, _FLEN]:
                lost, dup, a, b = d.fates.draw_arrays()
                self.fc[i] = np.where(lost, 0, np.where(dup, 2, 1))
                self.f1[i], self.f2[i] = a, b
                DI[i, _FPOS], DI[i, _FLEN] = 0, len(a)
        if (DI[:, _FREE_N] < 2).any():
            self.q = self._queues(self.q[0].shape[1])

    def _out(self) -> None:
        """The loop's counters, lateness and packet log rows into each Direction."""
        DI, DF = self.DI, self.DF
        for i, d in enumerate(self.dirs):
            r = DI[i]
            d.received, d.rate_dropped, d.forwarded = (int(r[_RECEIVED]), int(r[_RATE_DROPPED]),
                                                       int(r[_FORWARDED]))
            st = d.fates.stats
            st.sent, st.lost, st.duplicated = int(r[_SENT]), int(r[_LOST]), int(r[_DUP])
            d.queued_compiled = int(r[_HEAP_N])
            d.next, d.last_release = float(DF[i, _NEXT]), float(DF[i, _LAST_RELEASE])
            if not d.fifo:
                d.order = int(r[_ORDER])
            m = int(r[_LATE_N])
            if m:
                d.late.buffer().frombytes(self.L[i, :m].tobytes())
                if len(d.late.buffer()) >= rt.Histogram.PENDING:
                    d.late.settle()
                r[_LATE_N] = 0
            if d.log is not None:
                d.log.n = int(r[_LOG_N])
                if d.log.n == len(d.log.buf):
                    d.log.flush()
                r[_LOG_N] = d.log.n
