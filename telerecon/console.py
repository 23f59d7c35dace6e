"""The operator's console of ``telerecon local`` (and ``live``, whose local process has it).

One status line, on stderr: updated in place on a terminal (``\\r``, five times
a second), a plain line a second when stderr is not one, none with ``--quiet``::

    local t=12.0s  link up, age 1001 ms  1000 pkt/s  loss 0.0%  offset 0 (shared clock)
    misses 3 (0.03%)                                          (one line, folded here)

and an event line the moment the console sees something an operator should
know: the link goes down or comes back, a clock that looks wrong (samples
stamped in the future, the estimated offset jumping), a remote that restarted
(its session changes, or its sequence goes back).

Three parts, each testable alone:

* :class:`Status`: what the node knows at a tick (counters, the newest sample);
  :meth:`Status.of_local` reads it off a :class:`~telerecon.local.node.LocalNode`;
* :class:`Console`: the state machine, pure: :meth:`Console.feed` takes the
  time (any clock) and a Status, returns the :class:`Line` s to print;
* :class:`Printer`: writes Lines to a stream, in place on a terminal, plain
  otherwise, on a thread of its own (a blocked terminal, Ctrl-S, never
  stalls a tick: lines that find its queue full are dropped).

The node's hook is :meth:`Console.poll`, once a tick: it reads the status only
every :data:`POLL_S` of the console's clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

#: how often the node's status is read (s of the console's clock)
POLL_S = 0.1
#: status lines on a terminal (in place) and elsewhere (one line each), s apart
TTY_EVERY_S, PLAIN_EVERY_S = 0.2, 1.0
#: the window of packets per second and loss (s)
WINDOW_S = 1.0
#: an estimated clock offset that moves more than this between two polls has jumped (s)
OFFSET_JUMP_S = 1e-3
#: samples from the future are a clock error when the newest is ahead by more than this
#: (s): a late tick that catches up may use a sample a few ticks "ahead" of its own time
FUTURE_MARGIN_S = 0.01
#: lines the printer's queue holds before it drops them
PRINTER_CAPACITY = 64


@dataclass(frozen=True)
class Status:
    """What the local side knows after a tick (counters since its start)."""

    t: float  #: the tick's sim time (s)
    ticks: int = 0
    misses: int = 0  #: deadline misses
    packets: int = 0  #: state packets accepted (copies included)
    delivered: int = 0  #: distinct samples
    future: int = 0  #: ticks that used a sample stamped in the future
    link_downs: int = 0
    down: bool = False
    age_s: float | None = None  #: age of the sample in use at the tick (None: none in use)
    session: int | None = None  #: the newest sample's sender session
    seq: int | None = None  #: and its sequence number
    newest_age_s: float | None = None  #: the newest sample's age at the tick, unclipped
    offset: float | None = 0.0  #: remote clock minus local in use (None: not known yet)

    @classmethod
    def of_local(cls, node, chunk, t_local: float) -> Status:
        """A :class:`~telerecon.local.node.LocalNode` after the tick at local clock time
        ``t_local`` whose estimates are ``chunk``."""
        on = node.online
        st = on.stats
        p = on.newest
        off = on.offset
        newest = None if p is None or off is None else t_local - (p.t_sample - off)
        j = len(chunk.valid) - 1
        return cls(t=(on.tick - 1) * node.dt, ticks=node.ticks.ticks,
                   misses=node.ticks.deadline_misses, packets=st.packets,
                   delivered=st.delivered, future=st.future, link_downs=st.link_downs,
                   down=on.link_down,
                   age_s=float(chunk.age[j]) * node.dt if chunk.valid[j] else None,
                   session=None if p is None else p.session,
                   seq=None if p is None else p.seq, newest_age_s=newest, offset=off)


class Line(NamedTuple):
    kind: str  #: "status" (replaces the last one on a terminal) or "event" (stays)
    text: str


class Console:
    """The console's state machine (see the module's text).

    Parameters
    ----------
    dt : float
        The tick (s).
    period : int
        The remote sends a sample every ``period`` ticks (``channel.rate``): the
        loss is the share of the sequence numbers that never arrived.
    max_age_s : float
        ``local.max_age`` in force (s), said when the link goes down.
    clock : str
        ``"shared"``, ``"sync"`` or ``"lockstep"``: how the offset is shown.
    tty : bool
        Status lines every :data:`TTY_EVERY_S` (in place) rather than every
        :data:`PLAIN_EVERY_S`.
    emit : callable, optional
        Where :meth:`poll` sends the lines (a :class:`Printer`).
    now : callable
        The console's clock (s): only :meth:`poll` reads it.
    """

    def __init__(self, dt: float, period: int = 1, max_age_s: float = 0.0,
                 clock: str = "shared", tty: bool = False, emit=None, now=time.monotonic,
                 name: str = "local") -> None:
        self.dt, self.period, self.max_age_s = dt, max(1, int(period)), max_age_s
        self.clock, self.name = clock, name
        self.every = TTY_EVERY_S if tty else PLAIN_EVERY_S
        self.emit, self.now = emit, now
        self.last: Status | None = None
        self.events = 0
        self._window: list[tuple[float, Status]] = []
        self._next_status = -float("inf")
        self._next_poll = -float("inf")
        self._future = False  # samples from the future in the last poll
        self._down_since: float | None = None
        self.status_lines = 0

    # ---------------------------------------------------------------- the node's hook

    def poll(self, make_status, force: bool = False, now: float | None = None) -> None:
        """Once a tick: every :data:`POLL_S` (or now, ``force``), ``make_status()`` is fed
        and its lines emitted.  ``now`` (s) overrides the console's clock: a lockstep run
        polls on its simulated time, so it prints the same lines however fast it runs."""
        now = self.now() if now is None else now
        if now < self._next_poll and not force:
            return
        self._next_poll = now + POLL_S
        lines = self.feed(now, make_status())
        if lines and self.emit is not None:
            self.emit(lines)

    @property
    def next_poll(self) -> float:
        """The console's time (s) from which :meth:`poll` reads the status again."""
        return self._next_poll

    status_of = staticmethod(Status.of_local)

    def close(self) -> None:
        """The last status line (the run's end), then the printer's end."""
        if self.emit is not None:
            if self.last is not None:
                self.emit([Line("status", self.status_text(self.last))])
            close = getattr(self.emit, "close", None)
            if close is not None:
                close()

    # ---------------------------------------------------------------- the state machine

    def feed(self, now: float, st: Status) -> list[Line]:
        """The lines to print for ``st`` at time ``now``: the events since the last feed, and
        a status line when one is due (or an event came)."""
        prev = self.last
        out = [Line("event", self._tag(st) + e) for e in self._events(prev, st)]
        self.events += len(out)
        self.last = st
        self._window.append((now, st))
        while len(self._window) > 2 and self._window[1][0] <= now - WINDOW_S:
            self._window.pop(0)
        if out or now >= self._next_status:
            self._next_status = now + self.every
            out.append(Line("status", self.status_text(st)))
            self.status_lines += 1
        return out

    def _tag(self, st: Status) -> str:
        return f"{self.name} t={st.t:.1f}s  "

    def _events(self, prev: Status | None, st: Status) -> list[str]:
        ev: list[str] = []
        if prev is None:
            prev = Status(t=st.t, offset=None if self.clock == "sync" else 0.0)
        # the link
        if prev.delivered == 0 and st.delivered > 0:
            ev.append("first sample received" + (f", {_ms(st.age_s)} old"
                                                 if st.age_s is not None else ""))
        flaps = st.link_downs - prev.link_downs
        if st.down and not prev.down:
            self._down_since = st.t
            old = (f": the newest sample is {st.newest_age_s:.2f} s old"
                   if st.newest_age_s is not None else "")
            ev.append(f"LINK DOWN{old} (local.max_age {self.max_age_s:g} s); the observers "
                      "run on their models")
        elif prev.down and not st.down:
            since = self._down_since
            ev.append("link up again" + (f" after {st.t - since:.2f} s"
                                         if since is not None else ""))
            self._down_since = None
        if flaps > (1 if st.down and not prev.down else 0):
            n = flaps - (1 if st.down and not prev.down else 0)
            ev.append(f"link went down and came back {n} time{'s' if n > 1 else ''} "
                      f"since t={prev.t:.1f}s")
        # the remote
        if prev.session is not None and st.session is not None:
            if st.session != prev.session:
                ev.append(f"remote restarted: session {prev.session:08x} -> "
                          f"{st.session:08x}, sequence from {st.seq}")
            elif st.seq is not None and prev.seq is not None and st.seq < prev.seq:
                ev.append(f"remote restarted: its sequence went back from {prev.seq} to "
                          f"{st.seq}")
        # the clock
        fut = (st.future > prev.future and st.newest_age_s is not None
               and st.newest_age_s < -FUTURE_MARGIN_S)
        if fut and not self._future:
            ev.append(f"CLOCK LOOKS WRONG: samples stamped {-st.newest_age_s:.3f} s in the future "
                      f"({st.future} ticks so far)"
                      + ("; on two hosts use --clock sync" if self.clock == "shared" else ""))
        elif self._future and not fut:
            ev.append("clock: no sample from the future since the last report")
        self._future = fut
        if st.offset is not None and prev.offset is None and self.clock == "sync":
            ev.append(f"clock offset found: {st.offset:+.6f} s")
        elif st.offset is not None and prev.offset is not None and \
                abs(st.offset - prev.offset) > OFFSET_JUMP_S:
            ev.append(f"CLOCK OFFSET JUMPED by {1e3 * (st.offset - prev.offset):+.1f} ms "
                      f"to {st.offset:+.6f} s")
        return ev

    def rates(self) -> tuple[float | None, float | None]:
        """Packets per second and loss (a fraction) over the last :data:`WINDOW_S`."""
        if len(self._window) < 2:
            return None, None
        (t0, a), (t1, b) = self._window[0], self._window[-1]
        if t1 <= t0:
            return None, None
        pps = (b.packets - a.packets) / (t1 - t0)
        loss = None
        if a.session is not None and a.session == b.session and b.seq is not None \
                and a.seq is not None and b.seq > a.seq:
            expected = (b.seq - a.seq) / self.period
            loss = min(1.0, max(0.0, 1.0 - (b.delivered - a.delivered) / expected))
        return pps, loss

    def status_text(self, st: Status) -> str:
        if st.delivered == 0:
            link = "link waiting: no sample yet"
        elif st.down:
            link = "LINK DOWN" + (f", newest {st.newest_age_s:.2f} s old"
                                  if st.newest_age_s is not None else "")
        else:
            link = "link up" + (f", age {_ms(st.age_s)}" if st.age_s is not None else "")
            if self._future and st.newest_age_s is not None:  # aged 0: the age means nothing
                link += f" (stamped {-st.newest_age_s:.3f} s ahead)"
        pps, loss = self.rates()
        if self.clock == "lockstep":
            off = "lockstep clock"
        elif st.offset is None:
            off = "offset not known yet"
        elif self.clock == "shared":
            off = "offset 0 (shared clock)"
        else:
            off = f"offset {st.offset:+.6f} s"
        miss = f"misses {st.misses}" + (f" ({100 * st.misses / st.ticks:.2f}%)"
                                        if st.ticks else "")
        return (f"{self._tag(st)}{link}  "
                f"{'-' if pps is None else f'{pps:.0f}'} pkt/s  "
                f"loss {'-' if loss is None else f'{100 * loss:.1f}%'}  {off}  {miss}")


def _ms(s: float | None) -> str:
    return "-" if s is None else f"{1e3 * s:.0f} ms"


class Printer:
    """Writes :class:`Line` s to ``stream``: on a terminal the status line in place
    (``\\r``, cleared to the end; an event above it), else one line each.

    ``background``: on a thread of its own, through a queue of
    :data:`PRINTER_CAPACITY` lines (those that find it full are dropped and
    counted in ``dropped``), so a blocked stream never blocks the caller.
    """

    CLEAR = "\x1b[K"

    def __init__(self, stream, tty: bool | None = None, background: bool = True) -> None:
        self.stream = stream
        if tty is None:
            try:
                tty = stream.isatty()
            except (AttributeError, ValueError):
                tty = False
        self.tty = bool(tty)
        self.dropped = 0
        self._shown: str | None = None  # the status line on screen (a terminal)
        self._worker = None
        if background:
            from telerecon.logthread import BoundedWorker

            self._worker = BoundedWorker(self._write, PRINTER_CAPACITY, "telerecon-console")

    def __call__(self, lines: list[Line]) -> None:
        if self._worker is None:
            self._write(lines)
        elif not self._worker.put(lines):
            self.dropped += len(lines)

    def _write(self, lines: list[Line]) -> None:
        out = []
        redraw = False
        for ln in lines:
            if not self.tty:
                out.append(ln.text + "\n")
            elif ln.kind == "status":
                self._shown, redraw = ln.text, False
                out.append("\r" + ln.text + self.CLEAR)
            else:  # above the status line, drawn again below it unless a new one follows
                out.append("\r" + ln.text + self.CLEAR + "\r\n")
                redraw = True
        if redraw and self._shown is not None:
            out.append(self._shown)
        self.stream.write("".join(out))
        self.stream.flush()

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close(timeout=2.0)
        if self.tty and self._shown is not None:
            self.stream.write("\r\n")
            self.stream.flush()
            self._shown = None


def for_local(cfg, clock: str, stream, lockstep: bool = False) -> Console:
    """The console of a local process of ``cfg`` printing to ``stream``."""
    from telerecon.local.online import live_max_age
    from telerecon.local.pipeline import max_age_steps

    dt = cfg.sim.dt
    printer = Printer(stream)
    age = max_age_steps(cfg) if lockstep else live_max_age(cfg)
    return Console(dt, period=max(cfg.channel.link_model(dt).period, 1), max_age_s=age * dt,
                   clock="lockstep" if lockstep else clock, tty=printer.tty, emit=printer)
