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
from telerecon.channel.packets import LinkFates, LinkModel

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
    queued_compiled: int = 0  #: copies in the compiled loop's queue (relayloop.RelayLoop)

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

    def kind_seq(self, data: bytes) -> tuple[int, int] | str:
        """(kind, seq) of a datagram of this direction's kind or a TICK (lockstep), or the
        reason it is malformed: :func:`wire.decode`'s verdict, the well-formed ones of
        ours found by :meth:`admit`'s check first (their length, first 8 bytes and no NaN
        or inf: ~1 µs, decode ~5)."""
        size = len(data)
        if (size == self.size and data.startswith(self.prefix)
                or size == _TICK_SIZE and data.startswith(_TICK_PREFIX)) and \
                b"\x7f" not in (hi := data[27::8]) and b"\xff" not in hi:
            return (self.kind if size == self.size else wire.TICK), _SEQ.unpack_from(data, 12)[0]
        p = wire.decode(data, self.n, (self.kind, wire.TICK))
        return p if isinstance(p, str) else (p.kind, p.seq)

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
#: a TICK's length and first 8 bytes
_TICK_SIZE = wire.size(wire.TICK, 0)
_TICK_PREFIX = wire.HEADER.pack(wire.MAGIC, wire.VERSION, wire.TICK, 0, 0, 0, 0.0)[:8]


def _drain_data(sock: socket.socket) -> list[bytes]:
    """Every datagram waiting on ``sock``, without arrival stamps (lockstep needs none):
    :func:`realtime.drain`'s loop."""
    out = []
    ready = rt._poller(sock)
    recv = sock.recv
    while ready(0):
        try:
            out.append(recv(wire.MAX_DATAGRAM))
        except (BlockingIOError, InterruptedError):
            break
        except ConnectionRefusedError:  # an ICMP error from an earlier send: not data
            continue
    return out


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
            from telerecon.channel.relayloop import RelayLoop

            loop = RelayLoop.make(self, [], 1.0, 1.0, -math.inf)
            if loop is not None:
                loop.run(lambda: False)  # its end has passed: it returns at once
        rt.quiet_gc()
        # a release waits for no other task's slice (under SCHED_FIFO it waits for none)
        self.slice_us = rt.short_slice() if self.rt_priority is None else None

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
        from telerecon.channel.relayloop import RelayLoop

        loop = RelayLoop.make(self, waited_dirs, every, cap, end)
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

    def _lockstep_many(self, d: Direction, packets: list) -> None:
        """Take ``(seq, datagram)`` pairs of d's kind in their order, drawing their fates in
        one call: the stream is drawn packet by packet whatever the chunking, and the
        copies are put in the order one call per packet gives (each packet's own copies
        right after it), so the same copies get the same order."""
        keep = []
        for seq, data in packets:
            d.received += 1
            if seq % d.period:
                d.rate_dropped += 1
                continue
            keep.append((seq, data))
        if not keep:
            return
        f = d.fates
        if not f._varies:
            # one packet at a time from the fates drawn 1024 ahead (LinkFates.delays_one:
            # delays's arithmetic, the same stream), LinkFates.arrivals' arithmetic per copy;
            # no numpy call per read (~40 us each)
            dt, fifo = f.dt, not f.m.reorder
            for seq, data in keep:
                for delay in f.delays_one(seq):
                    a = seq + math.ceil(delay / dt - 1e-9)
                    if fifo:  # LinkFates.arrivals: never before one sent earlier
                        if a < f._last_arrival:
                            a = f._last_arrival
                        f._last_arrival = a
                    d.order += 1
                    heapq.heappush(d.pending, (a, d.order, data))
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
            for data in _drain_data(up.sock):
                p = up.kind_seq(data)
                if isinstance(p, str):
                    up.malformed[p] += 1
                    continue
                if p[0] == wire.COMMAND:
                    seen.add(p[1])
                    batch.append((p[1], data))
            self._lockstep_many(up, batch)
            while k_up < steps and k_up - k_down < LOCKSTEP_WINDOW and k_up in seen:
                seen.discard(k_up)
                self._deliver(up, k_up)
                k_up += 1
                moved = True
            # the states first, then the TICKs in order: a state that came after TICK j
            # was sent at a later step, so it cannot be due at step j
            batch, ticks = [], []
            for data in _drain_data(down.sock):
                p = down.kind_seq(data)
                if isinstance(p, str):
                    down.malformed[p] += 1
                elif p[0] == wire.TICK:
                    ticks.append(p[1])
                else:
                    batch.append((p[1], data))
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
        return {"process": "link", "rt_priority": self.rt_priority, "slice_us": self.slice_us,
                "cpu_fraction": self.cpu.fraction() if self.cpu else None,
                "waits_on": self.waits_on, "up": self.up.stats(),
                "down": self.down.stats()}


#: a direction the relay does not wait on is read at least this often (s)
POLL_S = 0.001

#: a polled direction is read at least this often (s), however long its delay
POLL_MAX_S = 0.01

#: a lockstep relay gives up when a peer is silent this long
LOCKSTEP_TIMEOUT_S = 20.0

#: how many steps a lockstep remote may run ahead of the local side (and the local
#: side's commands ahead of its estimates): the waiting of the three overlaps
LOCKSTEP_WINDOW = 64

