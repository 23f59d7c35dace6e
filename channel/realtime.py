"""What every live process shares: its socket, its tick clock, and bounded statistics.

On one host the processes share ``time.monotonic`` (CLOCK_MONOTONIC), so a
time stamp one of them writes into a datagram means the same instant to the
others; across hosts ``--clock sync`` estimates the offset
(:mod:`telerecon.channel.clocksync`).  Nothing here grows with the length of
a run: latencies go into a fixed histogram, not a list.
"""

from __future__ import annotations

import array
import contextlib
import errno
import functools
import math
import os
import select
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from telerecon.channel import wire

clock = time.monotonic


class LiveError(Exception):
    """A live process cannot go on (a busy port, an address that does not parse): exit 2."""


def parse_address(text: str, flag: str) -> tuple[str, int]:
    """``HOST:PORT`` (IPv4 or a name; ``[v6]:port``) as a (host, port) pair, or LiveError."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise LiveError(f"{flag} wants HOST:PORT, got {text!r}")
    host = host.strip("[]")
    try:
        p = int(port)
    except ValueError:
        raise LiveError(f"{flag} wants HOST:PORT with a numeric port, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise LiveError(f"{flag}: port {p} is not in 0..65535")
    try:  # a name is resolved once, here: a send to a name that does not resolve is silent
        host = socket.getaddrinfo(host, p, type=socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError) as e:
        raise LiveError(f"{flag}: cannot resolve {host!r} ({e})") from None
    return host, p


#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS): the kernel stamps each datagram on arrival
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")


def udp_socket(host: str, port: int, flag: str) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port); a busy port is a LiveError.

    The kernel stamps every datagram when it arrives (``SO_TIMESTAMPNS``), so
    :func:`drain` reports the arrival, not when this process got round to
    reading it: a receiver busy with its tick does not count as transport.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    s = socket.socket(family, socket.SOCK_DGRAM)
    try:
        # room for a few seconds of 1 kHz traffic when a process stalls
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        s.bind((host, port))
    except OSError as e:
        s.close()
        why = "is in use" if e.errno == errno.EADDRINUSE else f"cannot be bound ({e.strerror})"
        raise LiveError(f"{flag} {host}:{port} {why}") from None
    s.setblocking(False)
    return s


def free_udp_ports(host: str, count: int) -> list[int]:
    """``count`` UDP ports free on ``host`` right now (bound once, then released)."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def drain(sock: socket.socket, limit: int = 10_000) -> list[tuple[bytes, float]]:
    """Every datagram waiting on ``sock`` (at most ``limit``), each with its arrival time.

    The arrival time is the kernel's stamp (wall clock, taken back to the
    monotonic clock), or the time of reading where there is none.
    """
    out: list[tuple[bytes, float]] = []
    ready = _poller(sock)
    # a zero-timeout poll ends the loop where a recvmsg that fails would (an OSError
    # raised and formatted for every read of an empty socket: ~2.5 µs, the poll ~0.8)
    while len(out) < limit and ready(0):
        try:
            data, anc, _, _ = sock.recvmsg(wire.MAX_DATAGRAM, ANC_SIZE)
        except (BlockingIOError, InterruptedError):
            break
        except ConnectionRefusedError:  # an ICMP error from an earlier send: not data
            continue
        out.append((data, arrival(anc)))
    return out


def arrival(anc) -> float:
    """The arrival time (monotonic clock, s) of a datagram whose ``recvmsg`` ancillary
    data is ``anc``: the kernel's stamp, or now where there is none."""
    for level, kind, payload in anc:
        if kind == _SO_TIMESTAMPNS and level == _SOL_SOCKET and len(payload) >= 16:
            sec, ns = _TIMESPEC.unpack_from(payload)
            # the kernel stamps in CLOCK_REALTIME
            sh = monotonic_shift_ns
            return (sec * 1_000_000_000 + ns + (sh.value if clock() < sh.next else sh())) * 1e-9
    return clock()


_SOL_SOCKET = socket.SOL_SOCKET


#: ancillary room for one SO_TIMESTAMPNS message
ANC_SIZE = 64


def _poller(sock: socket.socket):
    """``poll`` of ``sock`` for input, made once per file descriptor (poll works on the
    number: a socket that later gets a closed one's number is polled right)."""
    fd = sock.fileno()
    p = _POLLERS.get(fd)
    if p is None:
        if fd < 0:  # closed: the recvmsg raises, as it always did
            return lambda _t: True
        po = select.poll()
        po.register(fd, select.POLLIN)
        p = _POLLERS[fd] = po.poll
    return p


_POLLERS: dict[int, object] = {}


class _Shift:
    """``CLOCK_MONOTONIC - CLOCK_REALTIME`` (ns), measured once a second, not at each drain.

    It changes only when the wall clock is set (NTP's slewing moves both clocks
    alike), so a reading a second old is as good as a new one, and cheaper (each
    reading is three clock calls, up to five times).  A new reading replaces the
    one in use when it is as tight, or when it is farther from it than both
    brackets allow (the clock was set).
    """

    EVERY_S = 1.0
    TIGHT_NS = 5_000

    def __init__(self) -> None:
        self.value = 0
        self.width = -1  # no reading yet
        self.next = -math.inf

    def __call__(self) -> int:
        now = clock()
        if now >= self.next:
            self.next = now + self.EVERY_S
            width, value = _bracket()
            if (self.width < 0 or width <= max(self.width, self.TIGHT_NS)
                    or abs(value - self.value) > width + self.width):
                self.value, self.width = value, width
        return self.value


def _bracket() -> tuple[int, int]:
    """(width, offset) ns of the tightest of up to five monotonic-realtime-monotonic reads.

    The two clocks cannot be read at one instant: the realtime reading is taken
    against the middle of the tightest bracket.  A process preempted between two
    plain reads would otherwise shift every stamp by the preemption (a relay would
    release packets early by as much)."""
    best = None
    for _ in range(5):
        a, w, b = time.monotonic_ns(), time.time_ns(), time.monotonic_ns()
        if best is None or b - a < best[0]:
            best = (b - a, (a + b) // 2 - w)
        if b - a < _Shift.TIGHT_NS:
            break
    return best


#: the realtime -> monotonic shift (ns) the kernel's arrival stamps are converted with
monotonic_shift_ns = _Shift()


def send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> bool:
    """Send, never raise: a peer that is not there yet (or any more) is not an error."""
    try:
        sock.sendto(data, addr)
        return True
    except (BlockingIOError, ConnectionRefusedError, InterruptedError):
        return False
    except OSError:
        return False


class Histogram:
    """Quantiles of a latency stream in bounded memory, to a bounded relative error.

    Log-spaced bins: bin ``k`` holds ``[LO g^k, LO g^(k+1))`` with ``g = 1 + 2 REL``,
    and a quantile is its bin's geometric middle, so it is within ``REL`` (relative)
    of the sample it stands for (numpy's ``inverted_cdf`` percentile), at every scale
    from ``LO`` (1 µs) to ``HI`` (11.6 days).  Below ``LO`` (zero, or a clock that
    runs a little ahead) is one bin, read as the smallest value seen; every quantile
    is clipped to [min, max] seen, so ``p50 <= p99 <= max`` always holds.  2,800 bins
    of int64: 22 KB, whatever the run's length.

    :meth:`add` only appends to a buffer of :data:`PENDING` values, binned in one
    numpy pass when it is full or read: a process adds one a tick (or a packet),
    and binning each alone (a log, a floor, a min and a max in Python) cost ~1.5 µs.
    """

    REL = 0.005  # relative error of a quantile
    LO, HI = 1e-6, 1e6  # s
    _G = math.log1p(2 * REL)
    BINS = math.ceil(math.log(HI / LO) / _G) + 2  # below LO, LO ... HI, above HI
    PENDING = 4096  #: values held before they are binned (32 KB)

    def __init__(self) -> None:
        self._bins = np.zeros(self.BINS, np.int64)
        self._count = 0
        self._min = math.inf
        self._max = -math.inf
        self._pending = array.array("d")

    def add(self, seconds: float) -> None:
        """One latency (s); NaN and infinities are not latencies and are left out."""
        p = self._pending
        p.append(seconds)
        if len(p) >= self.PENDING:
            self._bin_pending()

    def _bin_pending(self) -> None:
        if not self._pending:
            return
        x = np.frombuffer(self._pending, dtype=np.float64)
        x = x[np.isfinite(x)]
        if len(x):
            k = np.zeros(len(x), np.int64)
            big = x >= self.LO
            with np.errstate(divide="ignore"):
                k[big] = np.minimum(self.BINS - 1,
                                    1 + (np.log(x[big] / self.LO) / self._G).astype(np.int64))
            self._bins += np.bincount(k, minlength=self.BINS)
            self._count += len(x)
            self._min = min(self._min, float(x.min()))
            self._max = max(self._max, float(x.max()))
        del x
        del self._pending[:]  # in place: buffer() stays the one to append to

    def buffer(self) -> array.array:
        """The buffer :meth:`add` appends to: a hot loop may append to it itself (NaN
        and inf are left out when binned) and call :meth:`settle` once it holds
        :data:`PENDING` or more, so the memory stays bounded."""
        return self._pending

    def settle(self) -> None:
        """Bin what the buffer holds."""
        self._bin_pending()

    @property
    def bins(self) -> np.ndarray:
        self._bin_pending()
        return self._bins

    @property
    def count(self) -> int:
        self._bin_pending()
        return self._count

    @property
    def min(self) -> float:
        self._bin_pending()
        return self._min

    @property
    def max(self) -> float:
        self._bin_pending()
        return self._max

    def quantile(self, p: float) -> float | None:
        """The p-quantile (s), within REL of the sample of rank ceil(p n); None before
        any value."""
        self._bin_pending()
        if self._count == 0:
            return None
        rank = max(1, math.ceil(p * self._count))
        if rank == 1 or rank >= self._count:  # the extremes are kept exactly
            return self._min if rank == 1 else self._max
        k = int(np.searchsorted(np.cumsum(self._bins), rank))
        # the bin's geometric middle; the one below LO (and the one above HI) by the
        # extreme seen, which clipping gives
        v = self.LO * math.exp((k - 0.5) * self._G) if k > 0 else self._min
        return min(max(v, self._min), self._max)

    def summary_ms(self) -> dict[str, float | None]:
        """p50, p99 and max in ms (to 1 µs; the max exact)."""
        def ms(v):
            return None if v is None else round(v * 1e3, 3)
        return {"p50_ms": ms(self.quantile(0.5)), "p99_ms": ms(self.quantile(0.99)),
                "max_ms": ms(self.max if self.count else None)}


class CpuShare:
    """The share of one core this process has used since it was made (all its threads).

    On two cores shared by three live processes this is what decides the
    deadline misses: a process's every wake-up and send costs CPU here too.
    """

    def __init__(self) -> None:
        self.cpu0, self.wall0 = time.process_time(), clock()

    def fraction(self) -> float | None:
        wall = clock() - self.wall0
        return round((time.process_time() - self.cpu0) / wall, 4) if wall > 0 else None


@dataclass
class TickStats:
    """How a process kept time: ticks run, deadlines missed, lateness of each tick's start."""

    ticks: int = 0
    deadline_misses: int = 0  #: ticks whose work ended after the next tick was due
    lateness: Histogram = field(default_factory=Histogram)
    cpu: CpuShare = field(default_factory=CpuShare)
    slice_us: float | None = None  #: the tick thread's scheduler slice (:func:`short_slice`)

    def to_dict(self) -> dict:
        late = self.lateness.summary_ms()
        return {"ticks": self.ticks, "deadline_misses": self.deadline_misses,
                "lateness_p50_ms": late["p50_ms"], "lateness_p99_ms": late["p99_ms"],
                "lateness_max_ms": late["max_ms"], "cpu_fraction": self.cpu.fraction(),
                "slice_us": self.slice_us}


class Ticker:
    """Wall-clock ticks of ``dt`` from ``epoch``: sleep to each, measure how late it began.

    It sleeps (never spins: three live processes share two cores) to
    ``spin_s`` before the tick and then yields until it is due, which on
    Linux keeps the start of a tick within tens of microseconds.  A tick that
    is already late is not waited for; :meth:`due` says how many ticks are due
    now, so a process that fell behind catches up in one chunk instead of
    drifting.
    """

    def __init__(self, dt: float, epoch: float) -> None:
        self.dt = dt
        self.epoch = epoch
        self.stats = TickStats()
        precise_timers()

    def time_of(self, tick: int) -> float:
        return self.epoch + tick * self.dt

    def wait(self, tick: int, stop=lambda: False, sock: socket.socket | None = None,
             inbox: list | None = None) -> float:
        """Sleep until ``tick`` is due; return how late it began (s).

        With ``sock``, what arrived meanwhile is then read into ``inbox``, each
        datagram with the kernel's arrival stamp (:func:`drain`): the process
        need not wake for every datagram to know when it came, so it wakes
        once a tick (on two shared cores every wake-up costs a deadline's
        margin).
        """
        due = self.time_of(tick)
        while not stop():
            ahead = due - clock()
            if ahead <= 0:
                break
            # with 1 µs timer slack one sleep lands within tens of µs (the scheduler's)
            time.sleep(min(ahead, 0.05))
        if sock is not None:
            inbox.extend(drain(sock))
        return max(0.0, clock() - due)

    def due(self) -> int:
        """The newest tick whose time has come (-1 before the epoch)."""
        return math.floor((clock() - self.epoch) / self.dt)

    def record(self, tick: int, late: float, ticks_run: int = 1) -> None:
        """Count ``ticks_run`` ticks from ``tick``, begun ``late`` s after ``tick`` was due.

        A tick misses its deadline when its work ends after the next tick was
        due: every tick of a catch-up chunk whose deadline has passed by the
        end of the chunk counts, so a stall of 8 ms is about 8 misses, not one.
        """
        self.stats.ticks += ticks_run
        self.stats.lateness.add(late)
        passed = math.floor((clock() - self.epoch) / self.dt)  # ticks whose deadline passed
        self.stats.deadline_misses += max(0, min(ticks_run, passed - tick))


class Node:
    """What a live side's node shares: the start before tick 0, the tick loop and the end.

    A node sets ``sock``, ``logger``, ``files`` (its :class:`RowFile` s, or
    None), ``dt``, ``lockstep`` and ``epoch`` (None: now), and defines
    ``_warm_up``, ``_before_ticks``, ``_ticks``, ``_run_lockstep`` and ``_flush_log``.
    """

    slice_us: float | None = None  #: the tick thread's slice (:meth:`warm_up`)

    def run(self, steps: int, stop=lambda: False) -> None:
        """Run ``steps`` ticks (or until ``stop()``): on the wall clock from ``epoch``, or
        on the link's TICKs in lockstep.

        A process that fell behind runs every tick due in one chunk
        (``_ticks(k, m, inbox)`` for ticks k ... k + m - 1, with what arrived
        meanwhile), so it catches up instead of drifting.  ``_ticks`` returns
        False to end the run.
        """
        if self.lockstep:
            self._run_lockstep(steps, stop)
            return
        ticker = self._start_ticks(stop)
        k = 0
        inbox: list = []
        while k < steps and not stop():
            late = ticker.wait(k, stop, self.sock, inbox)
            if stop():
                break
            m = min(max(ticker.due() - k + 1, 1), steps - k)
            go_on = self._ticks(k, m, inbox)
            inbox.clear()
            ticker.record(k, late, m)
            k += m
            if not go_on:
                break

    def _start_ticks(self, stop) -> Ticker:
        """The start of a run on the wall clock, whichever loop runs it (this one, or a
        compiled one: remote/live.py, local/tickloop.py): the epoch (now, if none was
        given), the Ticker whose statistics the node reports, then ``_before_ticks``."""
        if self.epoch is None:
            self.epoch = clock()
        ticker = Ticker(self.dt, self.epoch)
        ticker.stats.slice_us = self.slice_us
        self.ticks = ticker.stats
        self._before_ticks(stop)
        return ticker

    def warm_up(self) -> None:
        """Make tick 0 like any other: compiled paths loaded, the collector quiet, the
        timers precise (call after building, before the epoch)."""
        self._warm_up()
        quiet_gc()  # after everything is built, before tick 0 (a full collection: ~40 ms)
        precise_timers()
        self.slice_us = short_slice()

    def close(self) -> None:
        if self.logger is not None:
            self._flush_log()
        for f in self.files:
            if f is not None:
                f.close()
        self.sock.close()


class RowSchema:
    """The columns of a :class:`RowFile`, by name: what its writer declares and its readers
    look up, so that no reader re-derives the layout from offsets.

    ``columns`` are names; a name ending in ``[n]`` is one column per joint (``n``
    of them), any other one column.  :meth:`layout` gives, for a given ``n``,
    each name (without the ``[n]``) its place in a row: an ``int`` for a single
    column, a ``slice`` for a per-joint block, in the order of ``columns`` and
    without gaps.
    """

    PER_JOINT = "[n]"

    def __init__(self, columns) -> None:
        self.columns = tuple(columns)
        self.names = tuple(c.removesuffix(self.PER_JOINT) for c in self.columns)
        if len(set(self.names)) != len(self.names):
            dup = sorted({x for x in self.names if self.names.count(x) > 1})
            raise ValueError(f"row schema: repeated column names {dup}")

    def width(self, n: int) -> int:
        return sum(n if c.endswith(self.PER_JOINT) else 1 for c in self.columns)

    def layout(self, n: int) -> dict[str, int | slice]:
        out: dict[str, int | slice] = {}
        at = 0
        for c, name in zip(self.columns, self.names, strict=True):
            if c.endswith(self.PER_JOINT):
                out[name] = slice(at, at + n)
                at += n
            else:
                out[name] = at
                at += 1
        return out


#: the log of each datagram a receiver took (the local's ``--rx-log``, the remote's
#: ``--cmd-log``): its sequence number, its send time stamp, its arrival (kernel) time
RX_LOG = RowSchema(("seq", "t_send", "t_recv"))


class RowFile:
    """Append fixed-width float64 rows to a file, a block at a time (bounded memory).

    The file is raw little-endian float64, ``width`` columns; a ``.json``
    beside it (written by the owner) names them.

    A full block is written by a thread of its own: the block is copied into a
    spare buffer the size of ``buf`` (14 to 46 µs for a 1024-row block) and the
    thread writes that, while the caller's loop goes on filling ``buf`` (the
    compiled loops write into it in place, so it stays the same array).  A write
    in the caller's thread held a live node's tick 120 to 190 µs at the median,
    0.26 to 1.7 ms at p99 and up to 5 ms (the page cache's pages allocated as
    the file grows).  A flush waits for the thread's last write only if that one
    is not done yet (a block later, normally a second or more); :meth:`close`
    waits for every write.  A write that failed raises at every flush and close after.
    """

    def __init__(self, path: str, width: int, block: int = 1024) -> None:
        self.path = path
        self.width = width
        # one buffer seen two ways: numpy rows (an array row) and raw bytes (a tuple row,
        # packed by struct: a numpy row assigned from a tuple costs ~0.8 µs, this ~0.2)
        self._raw = bytearray(8 * width * block)
        self.buf = np.frombuffer(self._raw, dtype="<f8").reshape(block, width)
        self._pack = struct.Struct(f"<{width}d").pack_into
        self.n = 0
        self.rows = 0
        self.f = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = _BlockWriter(self.f, len(self._raw))

    def add(self, row) -> None:
        if type(row) is tuple:
            self._pack(self._raw, 8 * self.width * self.n, *row)
        else:
            self.buf[self.n] = row
        self.n += 1
        if self.n == len(self.buf):
            self.flush()

    def add_rows(self, rows: np.ndarray) -> None:
        """:meth:`add` of each row of ``rows`` (k, width), by blocks: the same bytes."""
        at = 0
        while at < len(rows):
            take = min(len(rows) - at, len(self.buf) - self.n)
            self.buf[self.n:self.n + take] = rows[at:at + take]
            self.n += take
            at += take
            if self.n == len(self.buf):
                self.flush()

    def flush(self) -> None:
        """Hand the rows so far to the writing thread (written soon, in order)."""
        if self.n:
            self._writer.put(memoryview(self._raw)[: 8 * self.width * self.n])
            self.rows += self.n
            self.n = 0

    def close(self) -> None:
        if not self.f.closed:
            try:
                self.flush()
                self._writer.close()
            finally:
                self.f.close()


class _BlockWriter:
    """A thread that writes one block at a time to ``f``, from a spare buffer of its own."""

    def __init__(self, f, size: int) -> None:
        self.f = f
        self.spare = bytearray(size)
        self.size = 0  # bytes of ``spare`` to write (0: none waiting)
        # a write that failed, raised by every put and by close from then on: the thread has
        # ended, and a block handed to it would be lost (and the next put would wait forever)
        self.error: BaseException | None = None
        self.closing = False
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._run, name="rowfile-writer", daemon=True)
        self.thread.start()

    def put(self, block: memoryview) -> None:
        with self.cond:
            while self.size and self.error is None:  # the last block not written yet
                self.cond.wait()
            self._raise()
            n = len(block)
            self.spare[:n] = block
            self.size = n
            self.cond.notify_all()

    def close(self) -> None:
        with self.cond:
            self.closing = True
            self.cond.notify_all()
        self.thread.join()
        self._raise()

    def _raise(self) -> None:
        if self.error is not None:
            raise self.error

    def _run(self) -> None:
        while True:
            with self.cond:
                while not self.size and not self.closing:
                    self.cond.wait()
                n = self.size
                if not n:
                    return  # closing, nothing left
            try:  # outside the lock: a flush waits only for a block still being written
                self.f.write(memoryview(self.spare)[:n])
                self.f.flush()
            except BaseException as e:  # noqa: BLE001 - raised in the owner's thread
                with self.cond:
                    self.error = e
                    self.size = 0
                    self.cond.notify_all()
                return
            with self.cond:
                self.size = 0
                self.cond.notify_all()


def read_rows(path: str, width: int) -> np.ndarray:
    """The rows a :class:`RowFile` wrote (a torn last row, from a kill, is left out).

    Memory-mapped: a long run's file is paged in as it is read, not loaded whole.
    """
    rows = os.path.getsize(path) // (8 * width)
    if rows == 0:
        return np.zeros((0, width))
    return np.memmap(path, dtype="<f8", mode="r", shape=(rows, width))


def quiet_gc() -> None:
    """Before tick 0: move every object built so far out of the collector's sight.

    numba, llvmlite, MuJoCo and Rerun leave about a million objects behind; a
    full collection walks them all (tens of ms, a burst of missed ticks) while
    the ticks themselves allocate only short-lived arrays.  ``gc.freeze`` keeps
    the collector for those and spares it the rest.
    """
    import gc

    gc.collect()
    gc.freeze()


def precise_timers() -> None:
    """Ask Linux for 1 µs timer slack (default 50 µs): a sleep then ends when it should."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK


#: the scheduler slice a tick thread asks for (ns; the kernel's least)
TICK_SLICE_NS = 100_000
#: sched_setattr and sched_getattr by machine (Linux's syscall numbers)
_SCHED_ATTR_CALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}


def short_slice(ns: int = TICK_SLICE_NS) -> float | None:
    """Ask Linux for a short scheduler slice for this thread (``sched_runtime`` of its
    ``sched_attr``, SCHED_OTHER and its nice value kept; no privilege needed): the slice in
    force, in µs, read back from the kernel; None where there is none to ask for (not
    Linux, another machine, a kernel before 6.12, refused).

    Linux's EEVDF scheduler (6.6 on; a task's own slice from 6.12) lets a task that
    wakes with a shorter slice than the one running preempt it at once; with the
    default slice (1.4 ms read here) a tick thread that wakes behind a busy task can
    wait for that task's slice to end, and a tick of 1 ms is missed.  Three bare 1 kHz
    loops on this machine's two cores (benchmarks/slice.py, 12 alternated pairs, 21 Dec):
    beside two busy processes, misses 1.1-4.4 % with the default slice and 0.2-2.0 % with
    this one; alone 0.3-20 % and 0.1-14 %; fewer in 11 pairs, as many in one.  Only the
    calling thread asks: the logging and console threads keep the default.
    """
    import ctypes

    libc, calls = _sched_calls()
    attr = sched_attr()
    if attr is None or attr[1] != os.SCHED_OTHER:  # (SCHED_FIFO, --rt-priority: kept)
        return None
    new = struct.pack(_SCHED_ATTR, 56, os.SCHED_OTHER, 0, attr[3], 0, ns, 0, 0, 0, 0)
    if libc.syscall(calls[0], 0, ctypes.create_string_buffer(new, 56), 0) != 0:
        return None
    got = sched_attr()
    return got[5] / 1000.0 if got is not None and got[5] else None


#: struct sched_attr, version 1 (56 bytes): size, policy, flags, nice, priority, runtime
#: (the fair class's slice), deadline, period, util_min, util_max
_SCHED_ATTR = "IIQiIQQQII"


@functools.cache
def _sched_calls():
    """libc and (sched_setattr, sched_getattr)'s syscall numbers here, or (None, None)
    (looked up once: a process asks at its start and reads back)."""
    calls = _SCHED_ATTR_CALLS.get(os.uname().machine) if sys.platform.startswith("linux") \
        else None
    if calls is None:
        return None, None
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True), calls
    except OSError:
        return None, None


def sched_attr(tid: int = 0) -> tuple | None:
    """The kernel's ``sched_attr`` of thread ``tid`` (0: this one), as :data:`_SCHED_ATTR`'s
    fields; None where it cannot be read."""
    import ctypes

    libc, calls = _sched_calls()
    if libc is None:
        return None
    buf = ctypes.create_string_buffer(56)
    if libc.syscall(calls[1], tid, buf, 56, 0) != 0:
        return None
    return struct.unpack(_SCHED_ATTR, buf.raw)


def check_rt_priority(priority: int) -> None:
    """A :class:`LiveError` unless ``priority`` is one ``SCHED_FIFO`` has (1-99 on Linux)."""
    lo, hi = ((os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO))
              if hasattr(os, "SCHED_FIFO") else (1, 99))
    if not lo <= priority <= hi:
        raise LiveError(f"--rt-priority must be {lo} to {hi}, got {priority}")


def realtime_priority(priority: int | None) -> int | None:
    """Run this process under ``SCHED_FIFO`` at ``priority`` (1-99); None leaves it as is.

    The link emulator's job is to release each packet when it is due; under
    the default scheduler it waits behind the nodes' ticks on two shared
    cores, under ``SCHED_FIFO`` it preempts them (as the kernel's netem does
    from its soft interrupt).  Returns the priority in force.  Needs root,
    ``CAP_SYS_NICE`` or an ``rtprio`` limit: otherwise a :class:`LiveError`.
    """
    if priority is None:
        return None
    check_rt_priority(priority)
    if not hasattr(os, "SCHED_FIFO"):
        raise LiveError("--rt-priority: this system has no SCHED_FIFO")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise LiveError("--rt-priority: SCHED_FIFO is not permitted here (it needs root, "
                        "CAP_SYS_NICE or an rtprio limit)") from None
    return os.sched_getparam(0).sched_priority


def session_id() -> int:
    """A fresh 32-bit session id for a sender (a restarted process gets another)."""
    return int.from_bytes(os.urandom(4), "little") or 1
