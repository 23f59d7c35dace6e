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
sends it (``LocalNode._command``'s bytes: the reference's row evaluated ahead, in blocks
Python refills); Python then runs the rest of the tick (``_after_command``).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.channel.libc import (
    c64_6,
    kernel_stamp,
    libc_address,
    recv_one,
    sleep_until,
)
from telerecon.jit import njit
from telerecon.remote.tick import _now

#: libc's functions in FN, as remote/tick.py's loop has them (poll and sendto unused here)
LIBC = ("clock_gettime", "clock_nanosleep", "recvmsg", "sendto", "poll", "__errno_location")
FN_CLOCK, FN_SLEEP, FN_RECV, FN_SEND, FN_POLL, FN_ERRNO = range(6)
#: the wait's integer state I: the tick waited for, the steps, its phase, datagrams read
#: into the block so far, the socket, the shift (ns), a datagram held for a new shift, the
#: ticks due (the chunk's m); whether it sends the command, the first tick of the
#: reference's block, the tick whose command is sent (or whose row is to be evaluated),
#: the peer's address length
(I_K, I_STEPS, I_PHASE, I_N, I_FD, I_SHIFT, I_HELD, I_M, I_CMD, I_REF_K0, I_CMD_I,
 I_ADDRLEN) = range(12)
I_SIZE = 12
#: its float state F: the epoch, dt, when the shift is due, the tick's lateness
F_EPOCH, F_DT, F_SHIFT_NEXT, F_LATE = range(4)
F_SIZE = 4
#: phases: sleeping to the tick, reading what came, sending the command
PH_WAIT, PH_DRAIN, PH_SEND = range(3)
#: why it returned: the tick is due, its datagrams in the block (I_N of them), lateness
#: and m in F and I; a signal (its handler runs in Python); the tick is more than 50 ms
#: ahead (Python sleeps 50 ms, as Ticker.wait does, and looks at stop()); the shift is due
#: for a new reading (a datagram held); the block is full (Python takes its rows); the
#: command's reference row (tick I_CMD_I) is past the block (Python evaluates the next)
R_TICK, R_YIELD, R_SLEEP, R_SHIFT, R_FULL, R_REF = range(6)
#: Ticker.wait sleeps 50 ms at most between looks at stop()
MAX_SLEEP_S = 0.05


@njit(cache=True, nogil=True)  # its sleeps leave a logging thread the GIL
def local_wait(FN, I, F, ts, iov, msg, ctrl, rx, lens, stamps, cmd, cmd_f, cq, cqd, addr
               ):  # pragma: no cover - compiled
    """Ticker.wait(k, stop, sock, inbox) and Ticker.due of tick I[I_K], then (I_CMD) the
    command of the chunk's newest tick sent: returns R_* (see there); the state in I and
    F goes on where it was on the next call."""
    if I[I_PHASE] == PH_SEND:
        return _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, addr)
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
        I[I_PHASE] = PH_DRAIN
        I[I_N] = 0
        I[I_HELD] = 0
    while True:  # realtime.drain, each datagram into a row of rx with its arrival
        j = I[I_N]
        if j == len(lens):
            return R_FULL
        if I[I_HELD] == 0:
            iov[0] = rx[j].ctypes.data
            r = recv_one(FN[FN_RECV], FN[FN_ERRNO], I[I_FD], msg, len(ctrl))
            if r < 0:
                break
            lens[j] = r
        ns = kernel_stamp(msg, ctrl)  # realtime.arrival
        if ns >= 0:
            if _now(FN, ts) >= F[F_SHIFT_NEXT]:
                I[I_HELD] = 1
                return R_SHIFT
            stamps[j] = float(ns + I[I_SHIFT]) * 1e-9
        else:
            stamps[j] = _now(FN, ts)
        I[I_HELD] = 0
        I[I_N] = j + 1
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
    return _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, addr)


@njit(cache=True, inline="always")
def _put8(cmd, at, cmd_f):  # pragma: no cover - compiled
    """The 8 bytes of ``cmd_f[0]`` into ``cmd`` from byte ``at``."""
    b = cmd_f.view(np.uint8)
    for c in range(8):
        cmd[at + c] = b[c]


@njit(cache=True, inline="always")
def _send(FN, I, F, ts, cmd, cmd_f, cq, cqd, addr):  # pragma: no cover - compiled
    """LocalNode._command of tick I_CMD_I (a chunk's newest): its seq, send time (the clock
    read where ``_command`` reads it), t_ref and the reference's row into the datagram
    ``cmd`` (its constant header bytes packed by Python), then sendto, whose errors are
    ignored as ``_command`` ignores them.  ``cmd_f`` is a float64[1] seen as bytes."""
    i = I[I_CMD_I]
    r = i - I[I_REF_K0]
    if not 0 <= r < cq.shape[0]:
        return R_REF
    n = cq.shape[1]
    cmd_f.view(np.int64)[0] = i
    _put8(cmd, 12, cmd_f)
    cmd_f[0] = _now(FN, ts)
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


class Waiter:
    """A LocalNode's real-time run (``Node.run``'s loop) with :func:`local_wait` in place
    of Ticker.wait, drain and Ticker.due: the same inbox (each datagram's bytes and
    arrival), lateness and m, then the node's own ``_ticks`` and Ticker.record."""

    def __init__(self, node, fn: np.ndarray) -> None:
        self.node = node
        self.fn = fn
        self.I = np.zeros(I_SIZE, np.int64)
        self.F = np.zeros(F_SIZE)
        self.I[I_FD] = node.sock.fileno()
        self.F[F_DT] = node.dt
        self.rx = np.zeros((ROWS, wire.MAX_DATAGRAM), np.uint8)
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

    def _call(self) -> int:
        return local_wait(self.fn, self.I, self.F, self.ts, self.iov, self.msg, self.ctrl,
                          self.rx, self.lens, self.stamps, self.cmd, self.cmd_f, self.cq,
                          self.cqd, self.addr)

    def _take(self, inbox: list) -> None:
        """The block's datagrams into the inbox, as drain gives them."""
        rx, lens, st = self.rx, self.lens, self.stamps
        for j in range(int(self.I[I_N])):
            inbox.append((rx[j, :lens[j]].tobytes(), float(st[j])))
        self.I[I_N] = 0

    def run(self, steps: int, stop) -> None:
        node, I, F = self.node, self.I, self.F
        if node.epoch is None:
            node.epoch = rt.clock()
        ticker = rt.Ticker(node.dt, node.epoch)
        node.ticks = ticker.stats
        node._before_ticks(stop)
        F[F_EPOCH] = node.epoch
        I[I_STEPS], I[I_PHASE] = steps, PH_WAIT
        sh = rt.monotonic_shift_ns
        k = 0
        inbox: list = []
        while k < steps and not stop():
            I[I_K] = k
            while True:
                I[I_SHIFT], F[F_SHIFT_NEXT] = sh.value, sh.next
                why = self._call()
                if why == R_TICK:
                    break
                if why == R_REF:  # the reference's next block, evaluated as _command does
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
            ticker.record(k, float(F[F_LATE]), m)
            k += m
            if not go_on:
                break
