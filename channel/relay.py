"""``telerecon link``: a user-space link emulator, a UDP relay in both directions.

*up* carries the local side's commands to the remote under
``channel.forward.*``; *down* carries the remote's state packets to the local
side under ``channel.*``.  Each direction draws every packet's fate (lost,
delayed, duplicated) from :class:`~telerecon.channel.packets.LinkFates`
seeded as the simulated channel's, packet by packet from its sequence
number, so a live run and a simulated one meet the same link.  It is netem
without root (docs/LIVE.md shows the ``tc qdisc ... netem`` equivalent).

In real time a packet is forwarded when its delay has passed (to the
microsecond, not to the step); with ``reorder = false`` never before one that
came in earlier.  ``channel.rate`` is the sender's (the remote sends every
n-th tick); the relay also forwards only every n-th sequence number, so a
driver that sends every tick meets the same rate.

In lockstep the relay is the clock: step k begins when the local side's
command k has come in; it delivers the commands due at step k, then a TICK
to the remote; when the remote's TICK for k comes back (after its state
packet), it delivers the states due and a TICK to the local side.  The
arrival steps are the simulated channel's to the bit.

Datagrams that do not decode are counted per reason and dropped.
"""

from __future__ import annotations

import functools
import heapq
import math
import select
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.channel.libc import (
    EINTR,
    MONOTONIC,
    POLLIN,
    c32_4,
    c64_6,
    kernel_stamp,
    monotonic,
    recv_one,
)
from telerecon.channel.packets import LinkFates, LinkModel
from telerecon.jit import njit

if TYPE_CHECKING:  # pragma: no cover
    import socket

    from telerecon.config import Config

#: ``--packet-log FILE``: a row per copy the relay forwards, in ``FILE.up`` and ``FILE.down``
#: (the emulated delay it drew; when it let the copy out, on this host's clock)
PACKET_LOG = rt.RowSchema(("seq", "t_send", "delay", "t_out"))


@dataclass
class Direction:
    """One direction of the relay: its socket, target, link model and what it did."""

    name: str
    sock: socket.socket
    target: tuple[str, int]
    kind: int  #: the datagram kind it carries
    fates: LinkFates
    period: int
    n: int = 0  #: joints
    heap: list = field(default_factory=list)  #: (release time, order, datagram, delay) in real time
    pending: list = field(default_factory=list)  #: (arrival step, order, datagram) in lockstep
    received: int = 0
    forwarded: int = 0
    rate_dropped: int = 0
    malformed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(wire.REASONS, 0))
    late: rt.Histogram = field(default_factory=rt.Histogram)  #: release - due (s)
    last_release: float = -math.inf  #: FIFO in real time
    order: int = 0
    log: rt.RowFile | None = None  #: seq, t_send, delay, t_out of every forwarded copy
    queued_compiled: int = 0  #: copies in the compiled loop's queue (_RelayLoop)

    def __post_init__(self) -> None:
        m = self.fates.m
        # Real time: a link whose copies leave in the order they came in (FIFO, or one
        # delay for all) queues them in a deque, appended and popped at its ends, not in
        # a heap; its entries have the heap's shape (due, order, datagram, delay).
        self.fifo = (not m.reorder) or (m.jitter == 0 and m.amplitude == 0)
        self.queue: deque[tuple] = deque()
        self.next = math.inf  #: when the next queued copy is due (real time)
        # a datagram of this kind is whole and finite when it has this length, these
        # first 8 bytes and no 0x7f or 0xff in the high byte of any float64 (t_send at
        # 27, the values every 8 after): no exponent of all ones, which NaN and inf have
        self.size = wire.size(self.kind, self.n)
        self.prefix = wire.HEADER.pack(wire.MAGIC, wire.VERSION, self.kind, self.n, 0, 0,
                                       0.0)[:8]

    def in_flight(self) -> int:
        return len(self.heap) + len(self.queue) + len(self.pending) + self.queued_compiled

    def admit(self, data: bytes, t_in: float) -> None:
        """Queue the copies of a datagram that came in at ``t_in`` (real time), or count
        why it was dropped."""
        if len(data) == self.size and data.startswith(self.prefix) and \
                b"\x7f" not in (hi := data[27::8]) and b"\xff" not in hi:
            seq = _SEQ.unpack_from(data, 12)[0]
        else:  # not a well-formed datagram of ours, or a finite one with a huge value
            p = wire.decode(data, self.n, (self.kind,))
            if isinstance(p, str):
                self.malformed[p] += 1
                return
            seq = p.seq
        self.received += 1
        if self.period > 1 and seq % self.period:
            self.rate_dropped += 1
            return
        delays = self.fates.delays_one(seq)
        if self.fifo:
            for delay in delays:
                # never before a copy that came in earlier (a constant delay: already so)
                due = t_in + delay
                if due < self.last_release:
                    due = self.last_release
                if not self.queue:
                    self.next = due
                self.last_release = due
                self.queue.append((due, 0, data, delay))
            return
        for delay in delays:
            self.order += 1
            heapq.heappush(self.heap, (t_in + delay, self.order, data, delay))
        if delays:
            self.next = self.heap[0][0]

    def release(self, now: float) -> None:
        """Send every copy due by ``now`` (real time; call it when ``next <= now``)."""
        clock = rt.clock
        log = self.log
        sendto = self.sock.sendto
        target = self.target
        late = self.late.buffer().append
        sent = 0
        q = self.queue if self.fifo else self.heap
        pop = q.popleft if self.fifo else functools.partial(heapq.heappop, q)
        while q and q[0][0] <= now:
            due, _, data, delay = pop()
            try:
                sendto(data, target)
            except OSError:  # a peer not there yet (or any more): not an error
                pass
            now = clock()
            late(now - due)
            sent += 1
            if log is not None:
                seq, t_send = _SEQ.unpack_from(data, 12)
                log.add((seq, t_send, delay, now))
        self.next = q[0][0] if q else math.inf
        self.forwarded += sent
        if len(self.late.buffer()) >= rt.Histogram.PENDING:
            self.late.settle()

    def stats(self) -> dict:
        s = self.fates.stats
        late = self.late.summary_ms()
        return {"received": self.received, "sent": s.sent, "lost": s.lost,
                "duplicated": s.duplicated, "forwarded": self.forwarded,
                "in_flight": self.in_flight(),
                "rate_dropped": self.rate_dropped,
                "malformed_dropped": sum(self.malformed.values()),
                "malformed": {k: v for k, v in self.malformed.items() if v},
                "release_late_p50_ms": late["p50_ms"], "release_late_p99_ms": late["p99_ms"]}


#: a datagram's sequence number and send time stamp, at offset 12
_SEQ = struct.Struct("<Qd")


def min_delay(m: LinkModel) -> float:
    """The shortest delay ``m`` gives any packet (s): jitter only adds."""
    return max(0.0, m.delay - abs(m.amplitude))


def link_models(cfg: Config) -> tuple[LinkModel, LinkModel]:
    """(up, down): the forward link's model and the state link's."""
    dt = cfg.sim.dt
    return cfg.channel.forward.link_model(dt), cfg.channel.link_model(dt)


class Relay:
    """The link emulator.

    Parameters
    ----------
    cfg : Config
        ``channel.*`` (down), ``channel.forward.*`` (up), ``sim.seed``, ``sim.dt``.
    up, down : ((host, port), (host, port))
        Each direction's (listen, target).
    lockstep : bool
        Be the lockstep clock instead of a real-time relay.
    rt_priority : int, optional
        Relay under ``SCHED_FIFO`` at this priority (:func:`realtime.realtime_priority`).
    """

    def __init__(self, cfg: Config, up: tuple, down: tuple, *, lockstep: bool = False,
                 packet_log: str | None = None, rt_priority: int | None = None) -> None:
        self.cfg = cfg
        self.dt = cfg.sim.dt
        self.n = len(cfg.sim.q0)
        self.lockstep = lockstep
        m_up, m_down = link_models(cfg)
        seed = cfg.sim.seed
        # the simulated channel's streams: the state link's and the forward link's
        rng_down = np.random.default_rng([seed, 0x11CC])
        rng_up = np.random.default_rng([seed, 0xF0F0])
        self.session = rt.session_id()
        self.rt_priority = rt.realtime_priority(rt_priority)  # before any socket is open
        self.cpu: rt.CpuShare | None = None  #: from the start of the run
        self.waits_on: list[str] | None = None  #: the directions whose sockets it waits on
        s_up = rt.udp_socket(*up[0], "--up")
        try:
            s_down = rt.udp_socket(*down[0], "--down")
        except rt.LiveError:
            s_up.close()
            raise
        self.up = Direction("up", s_up, up[1], wire.COMMAND, LinkFates(m_up, self.dt, rng_up),
                            max(m_up.period, 1), self.n)
        self.down = Direction("down", s_down, down[1], wire.STATE,
                              LinkFates(m_down, self.dt, rng_down), max(m_down.period, 1),
                              self.n)
        if packet_log:
            self.up.log = rt.RowFile(packet_log + ".up", PACKET_LOG.width(self.n))
            self.down.log = rt.RowFile(packet_log + ".down", PACKET_LOG.width(self.n))
        rt.precise_timers()  # a release is due to the microsecond
        if not lockstep:  # the compiled loop's machine code loaded before the run
            loop = _RelayLoop.make(self, [], 1.0, 1.0, -math.inf)
            if loop is not None:
                loop.run(lambda: False)  # its end has passed: it returns at once
        rt.quiet_gc()

    # ------------------------------------------------------------------ real time

    def _admit(self, d: Direction, data: bytes, t_in: float) -> None:
        d.admit(data, t_in)

    def _release(self, d: Direction) -> None:
        d.release(rt.clock())

    def run(self, stop=lambda: False, steps: int | None = None) -> None:
        """Relay until ``stop()`` (real time), or for ``steps`` steps (lockstep)."""
        if self.lockstep:
            self._run_lockstep(steps or 0, stop)
            return
        self.cpu = rt.CpuShare()
        up, down = self.up, self.down
        dirs = (up, down)
        # A datagram sent to a socket somebody waits on wakes that process from the
        # sender's own send, which costs the sender tens of µs on a VM (an IPI) and the
        # relay a wake-up.  A direction none of whose packets can be due sooner than
        # 2 POLL_S after it came in is not waited on: its socket is read, with the
        # kernel's arrival stamps, every quarter of its shortest delay (from POLL_S to
        # POLL_MAX_S), so each packet is still queued well before it is due, and at
        # 1 kHz with d = 2 s a read takes ten packets, not one (each read ends with a
        # poll that finds the socket empty).
        waited_dirs = [d for d in dirs if min_delay(d.fates.m) < 2 * POLL_S]
        polled = [d for d in dirs if d not in waited_dirs]
        waited = [d.sock for d in waited_dirs]
        self.waits_on = [d.name for d in waited_dirs]
        every = min((max(POLL_S, min(POLL_MAX_S, min_delay(d.fates.m) / 4)) for d in polled),
                    default=math.inf)
        cap = every if polled else 0.05
        clock = rt.clock
        sel = select.select
        arrival = rt.arrival
        end = math.inf if steps is None else clock() + steps * self.dt  # --duration
        loop = _RelayLoop.make(self, waited_dirs, every, cap, end)
        if loop is not None:
            loop.run(stop)
            return
        polled_at = -math.inf
        while not stop():
            now = clock()
            if now >= end:
                break
            timeout = (up.next if up.next < down.next else down.next) - now
            timeout = cap if timeout > cap else max(timeout, 0.0)
            if waited:
                ready = sel(waited, [], [], timeout)[0]
                # one datagram a socket select found readable: what else waits makes the
                # next select return at once (a read of an empty socket is one syscall
                # and an OSError more per wake-up)
                for d in waited_dirs:
                    if d.sock in ready:
                        try:
                            data, anc, _, _ = d.sock.recvmsg(wire.MAX_DATAGRAM, rt.ANC_SIZE)
                        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                            continue  # nothing after all, or an ICMP error from a send
                        d.admit(data, arrival(anc))
            elif timeout > 0:
                time.sleep(timeout)
            now = clock()
            if polled and now - polled_at >= every:
                polled_at = now
                for d in polled:
                    for data, t_in in rt.drain(d.sock):
                        d.admit(data, t_in)
                now = clock()
            if up.next <= now:
                up.release(now)
            if down.next <= now:
                down.release(now)

    # ------------------------------------------------------------------ lockstep

    def _lockstep_data(self, d: Direction, p: wire.Packet, data: bytes) -> None:
        if p.kind != d.kind:
            return
        self._lockstep_many(d, [(p, data)])

    def _lockstep_many(self, d: Direction, packets: list) -> None:
        """:meth:`_lockstep_data` of ``(packet, datagram)`` pairs in their order, drawing
        their fates in one call: the stream is drawn packet by packet whatever the
        chunking, and the copies are put in the order one call per packet gives (each
        packet's own copies right after it), so the same copies get the same order."""
        keep = []
        for p, data in packets:
            if p.kind != d.kind:
                continue
            d.received += 1
            if p.seq % d.period:
                d.rate_dropped += 1
                continue
            keep.append((p.seq, data))
        if not keep:
            return
        seqs = np.array([q for q, _ in keep], np.int64)
        if len(keep) > 1 and not np.all(np.diff(seqs) > 0):  # not in order: one at a time
            for q, data in keep:
                self._lockstep_copies(d, np.array([q], np.int64), [data])
            return
        self._lockstep_copies(d, seqs, [data for _, data in keep])

    def _lockstep_copies(self, d: Direction, seqs: np.ndarray, datas: list) -> None:
        sends, arrivals = d.fates.arrivals(seqs)
        # originals in order, then the copies: each packet's copies right after it
        order = np.argsort(sends, kind="stable")
        at = {int(q): i for i, q in enumerate(seqs.tolist())}
        for j in order.tolist():
            d.order += 1
            heapq.heappush(d.pending, (int(arrivals[j]), d.order, datas[at[int(sends[j])]]))

    def _deliver(self, d: Direction, k: int) -> None:
        # the pending copies are a heap by (arrival step, order): the due ones in that order
        due = 0
        while d.pending and d.pending[0][0] <= k:
            rt.send(d.sock, heapq.heappop(d.pending)[2], d.target)
            d.forwarded += 1
            due += 1
        rt.send(d.sock, wire.tick(self.session, k, k * self.dt, due), d.target)

    def _run_lockstep(self, steps: int, stop) -> None:
        """Clock ``steps`` steps, pipelined: up to :data:`LOCKSTEP_WINDOW` steps' commands
        are delivered to the remote ahead of the states delivered to the local side.

        What each side receives, and in what order, is what one step at a time gives:
        the commands due at step k then TICK k (up), the states due at step k then TICK
        k (down), each direction's datagrams taken in the order they came.  Only the
        waiting overlaps: the remote steps k + 1 while the local side takes step k.
        (The remote never reads what the local side estimates, and the local side's
        commands follow its reference, so neither waits on the other.)
        """
        up, down = self.up, self.down
        k_up = k_down = 0  # the next step to deliver up, down
        seen: set[int] = set()  # commands (seq) in, not yet delivered
        idle = time.monotonic()
        while k_down < steps and not stop():
            moved = False
            batch = []
            for data, _ in rt.drain(up.sock):
                p = wire.decode(data, self.n, (up.kind, wire.TICK))
                if isinstance(p, str):
                    up.malformed[p] += 1
                    continue
                if p.kind == wire.COMMAND:
                    seen.add(p.seq)
                    batch.append((p, data))
            self._lockstep_many(up, batch)
            while k_up < steps and k_up - k_down < LOCKSTEP_WINDOW and k_up in seen:
                seen.discard(k_up)
                self._deliver(up, k_up)
                k_up += 1
                moved = True
            # the states first, then the TICKs in order: a state that came after TICK j
            # was sent at a later step, so it cannot be due at step j
            batch, ticks = [], []
            for data, _ in rt.drain(down.sock):
                p = wire.decode(data, self.n, (down.kind, wire.TICK))
                if isinstance(p, str):
                    down.malformed[p] += 1
                elif p.kind == wire.TICK:
                    ticks.append(p.seq)
                else:
                    batch.append((p, data))
            self._lockstep_many(down, batch)
            for seq in ticks:
                if seq == k_down and k_down < k_up:
                    self._deliver(down, k_down)
                    k_down += 1
                    moved = True
            if moved:
                idle = time.monotonic()
                continue
            if time.monotonic() - idle > LOCKSTEP_TIMEOUT_S:
                what = (f"command for step {k_up} from the local side" if k_up <= k_down
                        else f"TICK for step {k_down} from the remote")
                raise rt.LiveError(f"lockstep: no {what} in {LOCKSTEP_TIMEOUT_S:g} s")
            select.select([up.sock, down.sock], [], [], 0.2)

    def close(self) -> None:
        for d in (self.up, self.down):
            if d.log is not None:
                d.log.close()
            d.sock.close()

    def stats(self) -> dict:
        return {"process": "link", "rt_priority": self.rt_priority,
                "cpu_fraction": self.cpu.fraction() if self.cpu else None,
                "waits_on": self.waits_on, "up": self.up.stats(),
                "down": self.down.stats()}


def p_bytes(p: wire.Packet) -> bytes:
    """The datagram of a decoded packet (lockstep re-sends the command it waited for)."""
    head = wire.HEADER.pack(wire.MAGIC, wire.VERSION, p.kind, p.n, p.session, p.seq, p.t_send)
    return head + np.asarray(p.values, dtype="<f8").tobytes()


#: a direction the relay does not wait on is read at least this often (s)
POLL_S = 0.001

#: a polled direction is read at least this often (s), however long its delay
POLL_MAX_S = 0.01

#: a lockstep relay gives up when a peer is silent this long
LOCKSTEP_TIMEOUT_S = 20.0

#: how many steps a lockstep remote may run ahead of the local side (and the local
#: side's commands ahead of its estimates): the waiting of the three overlaps
LOCKSTEP_WINDOW = 64


# ------------------------------------------------------------------ the compiled relay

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
                    if DI[d, _FPOS] >= DI[d, _FLEN] or DI[d, _FREE_N] < 2:
                        return _R_NEED
                    r = _read(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix, store,
                              sseq, stsend, sdelay, hdue, hord, hslot, free, fc, f1, f2)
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
                    if DI[d, _FPOS] >= DI[d, _FLEN] or DI[d, _FREE_N] < 2:
                        return _R_NEED
                    r = _read(FN, I, F, DI, DF, d, ts, msg, ctrl, rx, rxf, rxq, prefix, store,
                              sseq, stsend, sdelay, hdue, hord, hslot, free, fc, f1, f2)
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


def _sockaddr(host: str, port: int) -> np.ndarray | None:
    """``struct sockaddr_in`` (or ``_in6``) of (host, port), as libc's sendto takes it
    (Linux's layout; 28 bytes either way), or None where the host is no numeric address."""
    import socket as so

    for family in (so.AF_INET, so.AF_INET6):
        try:
            a = so.inet_pton(family, host)
        except OSError:
            continue
        head = struct.pack("=H", family) + struct.pack(">H", port)
        raw = head + (a + bytes(8) if family == so.AF_INET else bytes(4) + a + bytes(4))
        out = np.zeros(28, np.uint8)
        out[:len(raw)] = np.frombuffer(raw, np.uint8)
        return out
    return None


def _aligned(size: int, at: int) -> np.ndarray:
    """``size`` zero bytes whose byte ``at`` lies on an 8-byte boundary (float64 views)."""
    raw = np.zeros(size + 8, np.uint8)
    off = (-(raw.ctypes.data + at)) % 8
    return raw[off:off + size]


class _RelayLoop:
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
             end: float) -> _RelayLoop | None:
        """The loop, or None where it cannot run (not Linux, a libc function or a target's
        address form not found, a delay that varies in time: its per-packet ``sin``)."""
        import sys

        from telerecon.channel.libc import libc_address

        dirs = (relay.up, relay.down)
        if not sys.platform.startswith("linux") or any(d.fates._varies for d in dirs):
            return None
        fn = [libc_address(name) for name in _LIBC]
        addrs = [_sockaddr(*d.target) for d in dirs]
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
            DI[i, _ADDRLEN], DI[i, _HAS_LOG] = 16 if addrs[i][0] == 2 else 28, d.log is not None
            DF[i, _NEXT], DF[i, _LAST_RELEASE] = math.inf, d.last_release
            st = d.fates.stats
            DI[i, _RECEIVED], DI[i, _RATE_DROPPED], DI[i, _FORWARDED] = (
                d.received, d.rate_dropped, d.forwarded)
            DI[i, _SENT], DI[i, _LOST], DI[i, _DUP] = st.sent, st.lost, st.duplicated
            DI[i, _ORDER] = d.order
        F[_END], F[_EVERY], F[_CAP], F[_POLLED_AT], F[_YIELD_S] = end, every, cap, -math.inf, 0.1
        I[_POLLED] = any(d not in waited for d in dirs)
        self.rx = _aligned(wire.MAX_DATAGRAM + 4, 20)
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
        self._tail = [self.fc, self.f1, self.f2, np.array(addrs), self.L,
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
