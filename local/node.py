"""The local side live: ``telerecon local``, an :class:`~telerecon.local.online.OnlineLocal`
on a socket and its own clock.

Each tick i (local time ``epoch + i dt``) it

1. sends the command for this tick: the reference at t = i dt (plus what the
   operator added), stamped with its send time t1;
2. feeds every datagram that has arrived to the observers' front end (the
   newest state sample and its age; malformed ones counted and dropped) and,
   with ``--clock sync``, every clock exchange to the offset estimate;
3. steps the observers to this tick and writes (and logs) their estimates.

A late tick is caught up in one chunk of the ticks that are due.  In
lockstep, tick i waits for the relay's TICK for step i instead of the clock.
"""

from __future__ import annotations

import functools
import json
import math
import select
import struct
import time
import warnings
from typing import TYPE_CHECKING

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.local.online import OnlineLocal, RecordedReference, warm_up
from telerecon.logthread import LOG_ROWS
from telerecon.remote.pipeline import sent_reference

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config
    from telerecon.local.pipeline import LocalChunk

#: a lockstep local gives up when the relay is silent this long
LOCKSTEP_TIMEOUT_S = 20.0
#: a catch-up of this many ticks or fewer runs the one-tick path per tick (OnlineLocal's
#: step_one equals its step bit for bit); a longer one is one chunk.  The batch path's
#: set-up costs about six one-tick steps on arm7_hard and twelve on ideal: a chunk of 8
#: costs 1.16 and 1.8 x its ticks one by one (benchmarks/catch_up.py).  In a slow hour's
#: live run on arm7_hard the chunks of 3 and more, at 2, took more of the local side's
#: CPU than all its single ticks (py-spy: 21 % of its samples against 16 %)
CATCH_UP_BY_TICKS = 8


_F8 = np.dtype("<f8")

# _feed's finite test is wire.decode's (inf * 0 is NaN, a datagram counted "nonfinite"):
# numpy's warning of it is silenced here as it is there
warnings.filterwarnings("ignore", "invalid value encountered in dot", RuntimeWarning,
                        module=__name__)


def estimate_columns(methods: list[str]) -> tuple[str, ...]:
    """The columns of the ``--estimates`` file, per joint where marked [n]: each tick's
    time stamp, whether a sample was in use and its age (ticks), the reference the
    local side commanded, and every method's x1 (q) and x2 (q̇) estimates."""
    return ("tick", "t", "valid", "age", "q_ref[n]",
            *(f"{q}/{m}[n]" for m in methods for q in ("x1", "x2")))


def estimate_schema(methods: list[str]) -> rt.RowSchema:
    """The ``--estimates`` file's schema: the scoring reads its columns by these names."""
    return rt.RowSchema(estimate_columns(methods))


def estimate_width(n: int, methods: list[str]) -> int:
    return estimate_schema(methods).width(n)


def estimate_row(tick: int, t: float, q_ref, chunk, j: int, methods: list[str]) -> list:
    """Tick ``tick``'s row of the estimates file (row ``j`` of ``chunk``, a
    :class:`~telerecon.local.pipeline.LocalChunk`), in :func:`estimate_columns`' order."""
    row = [tick, t, chunk.valid[j], chunk.age[j], *q_ref]
    for meth in methods:
        row += [*chunk.x1[meth][j], *chunk.x2[meth][j]]
    return row


class LocalNode(rt.Node):
    """The local process (see the module docstring).

    Parameters
    ----------
    cfg : Config
    listen, peer : (host, port)
        Where state packets arrive; where commands go.
    epoch : float, optional
        Clock time of tick 0 (default: when :meth:`run` starts).
    lockstep : bool
    estimates : str, optional
        Write every tick's estimates here (for the metrics after the run).
    operator : object, optional
        A :class:`~telerecon.local.operator.KeyboardOperator`: its offsets are
        added to the reference, and the twin is told what was really sent.
    clock_sync : ClockSync, optional
        Estimate the remote clock's offset from the command/state exchange.
    """

    def __init__(self, cfg: Config, listen: tuple[str, int], peer: tuple[str, int], *,
                 epoch: float | None = None, lockstep: bool = False,
                 estimates: str | None = None, operator=None, clock_sync=None,
                 logger=None, rx_log: str | None = None, console=None) -> None:
        self.cfg = cfg
        self.console = console  # the operator's console (telerecon/console.py), or None
        self._console_at: tuple | None = None  # the last tick's (chunk, t) the console saw
        self.dt = cfg.sim.dt
        self.n = len(cfg.sim.q0)
        self.lockstep = lockstep
        self.sock = rt.udp_socket(*listen, "--listen")
        self.peer = peer
        self.epoch = epoch
        self.session = rt.session_id()
        self.base_ref = sent_reference(cfg)
        self.operator = operator
        self.recorded = None
        if operator is not None:
            from telerecon.local.online import live_max_age
            from telerecon.local.pipeline import max_age_steps  # noqa: F401 - same package
            keep = live_max_age(cfg) + round(cfg.channel.forward.delay / self.dt) + 16
            self.recorded = RecordedReference(self.n, self.dt, keep)
        ref = self.recorded
        if ref is not None and cfg.channel.forward.delay > 0:
            from telerecon.remote.reference import LaggedReference
            ref = LaggedReference(ref, cfg.channel.forward.delay, self.dt)
        self.online = OnlineLocal(cfg, epoch=0.0 if lockstep else (epoch or 0.0),
                                  reference=ref, exact=lockstep)
        self.sync = clock_sync
        if clock_sync is not None:
            # the remote's stamps mean nothing here until the first exchange gives the offset
            self.online.offset = None
        self.estimates = (rt.RowFile(estimates, estimate_width(self.n, self.online.methods))
                          if estimates else None)
        # the one-tick path: the estimates row, each method's estimates written into it,
        # and the commands' reference from blocks (pure references only: local/fasttick.py)
        self._row, self._row_x = None, None
        if self.estimates is not None:
            self._row = np.zeros(self.estimates.width)
            # every method's x1, x2 in the row's order: (methods, 2, 1, n), written in place
            self._row_x = self._row[4 + self.n:].reshape(len(self.online.methods), 2, 1,
                                                          self.n)
        from telerecon.local.fasttick import TickReference, is_pure

        self._cmd_ref = (TickReference(self.base_ref, self.dt, clip=False)
                         if operator is None and is_pure(self.base_ref) else None)
        self.rx_log = rt.RowFile(rx_log, rt.RX_LOG.width(self.n)) if rx_log else None
        # the command datagram, built in place each tick: its header and t_ref by one
        # pack_into, q_r and qd_r copied into its payload (wire.command's bytes, without
        # its lists and its new bytes object)
        self._cmd = bytearray(wire.size(wire.COMMAND, self.n))
        self._cmd_head = struct.Struct(wire.HEADER.format + "d").pack_into
        self._cmd_x = np.frombuffer(self._cmd, "<f8", offset=wire.HEADER_SIZE + 8).reshape(
            2, self.n)
        # a state datagram's header and scalars by one unpack (_feed's fast check)
        self._state_len = wire.size(wire.STATE, self.n)
        self._state_head = struct.Struct(wire.HEADER.format + "d").unpack_from
        self._zeros = np.zeros(4 + 4 * self.n)  # decode's finite test: x . 0 == 0
        self.logger = logger
        self.ticks = rt.TickStats()
        self.latency = rt.Histogram()  # t4 - t_send: the one-way time as this side sees it
        self.commands_sent = 0
        # the rows for the logger since its last hand-over, in order: (chunk, t, q_ref), or a
        # block of the compiled wait's rows as it wrote them (rows, None, None)
        self._log_parts: list = []
        self._log_rows = 0
        self._blk: dict | None = None  # the logger's block of one-tick rows (_log_one)
        self._blk_n = 0
        self._was_down = False
        self.probes = 0  # replies to clock probes, stamped before tick 0
        from telerecon.local.tickloop import Waiter

        # the real-time wait, read and stamp compiled (local/tickloop.py), or None: Node.run's
        self._waiter = None if lockstep else Waiter.make(self)
        # and in lockstep the same loop waiting on the link's TICKs, where it can run it
        w = Waiter.make(self) if lockstep else None
        self._lock_waiter = w if w is not None and w.can_lockstep else None

    def _warm_up(self) -> None:
        """Run every compiled path once on a throwaway copy, before tick 0 (see
        :meth:`telerecon.remote.live.RemoteNode.warm_up`)."""
        c = warm_up(self.cfg, exact=self.lockstep)
        if self._cmd_ref is not None:
            self._cmd_ref.at(0)
        self.base_ref(np.array([0.0]))
        for w in (self._waiter, self._lock_waiter):
            if w is not None:
                w.warm()
        if self.logger is not None:
            for x in c.x1.values():
                self.logger.warm("local", x)

    # ------------------------------------------------------------------ pieces

    def _command(self, i: int, t_ref: float, m: int = 1) -> None:
        """Send the command of tick ``i + m - 1``; record those of ticks ``i ... i + m - 1``.

        A late process catches ``m`` ticks up at once and sends only the newest
        command, but the twin's record needs one row per tick (it is indexed by tick).
        """
        if self._cmd_ref is not None and t_ref == i * self.dt:
            # the reference at k dt, evaluated ahead; a catch-up sends the newest only (and
            # nothing records the others: _cmd_ref is None with an operator), that tick's
            q_all, qd_all = self._cmd_ref.at(i + m - 1)
            i, m, t_ref = i + m - 1, 1, (i + m - 1) * self.dt
            ts = None
        else:
            ts = t_ref + np.arange(m) * self.dt if m > 1 else np.array([t_ref])
            q_all, qd_all = self.base_ref(ts)
        if self.operator is not None:
            self.operator.poll()
            q_all = q_all + self.operator.offsets
        if self.recorded is not None:
            for j in range(m):
                self.recorded.add(q_all[j], qd_all[j])
        q_r = q_all[-1]
        i, t_ref = i + m - 1, (float(ts[-1]) if ts is not None else t_ref)
        x = self._cmd_x
        x[0] = q_r
        x[1] = qd_all[-1]
        self._cmd_head(self._cmd, 0, wire.MAGIC, wire.VERSION, wire.COMMAND, self.n,
                       self.session & 0xFFFFFFFF, i, rt.clock() if not self.lockstep else t_ref,
                       t_ref)
        try:  # rt.send's: a peer that is not there (yet) is not an error
            self.sock.sendto(self._cmd, self.peer)
        except OSError:
            pass
        self.commands_sent += 1
        self._q_ref = q_r

    def _ping(self) -> None:
        """With ``--clock sync``, a command before tick 0: the reference of t = 0, what the
        remote holds until its first command anyway.

        The remote echoes it in its first state packets, so the offset is known
        when the first sample arrives; without it no sample can be aged until a
        whole round trip (u + w) after tick 0.  ``live`` starts tick 0 late
        enough for it to arrive (:func:`telerecon.live.go_lead`).
        """
        q_r, qd_r = self.base_ref(np.array([0.0]))
        rt.send(self.sock, wire.command(self.session, 0, rt.clock(), 0.0, q_r[0], qd_r[0]),
                self.peer)

    def _feed(self, data: bytes, t4: float) -> wire.Packet | None:
        """Take one datagram that arrived at ``t4``; returns it if it is a TICK."""
        values = None
        if len(data) == self._state_len:  # a state packet's length: checked as decode does
            magic, version, kind, joints, session, seq, t_send, t_sample = \
                self._state_head(data)
            if magic == wire.MAGIC and version == wire.VERSION and kind == wire.STATE and \
                    joints == self.n:
                values = np.frombuffer(data, _F8, -1, wire.HEADER_SIZE)
                if not (math.isfinite(t_send) and values.dot(self._zeros) == 0.0):
                    values = None
        if values is None:  # anything else by decode, which says why it is refused
            # a TICK is the lockstep relay's; in real time it is as unexpected as a command
            p = wire.decode(data, self.n,
                            (wire.STATE, wire.TICK) if self.lockstep else (wire.STATE,))
            if isinstance(p, str):
                self.online.stats.datagrams += 1
                self.online.stats.malformed[p] += 1
                return None
            if p.kind == wire.TICK:
                return p
            session, seq, t_send, t_sample, values = p.session, p.seq, p.t_send, p.t_sample, \
                p.values
        if not self.lockstep:
            if self.sync is not None and values[1] > 0:  # echo_t1, echo_t2: an exchange
                self.sync.add(float(values[1]), float(values[2]), t_send, t4)
                if self.sync.offset is not None:
                    self.online.offset = self.sync.offset
            if self.online.offset is not None:
                self.latency.add(t4 - (t_send - self.online.offset))
        if self.rx_log is not None:
            self.rx_log.add((seq, t_send, t4))
        off = self.online.offset
        if not self.lockstep and off is not None and t_sample - off < self.epoch - self.dt / 2:
            self.probes += 1  # a clock probe's reply (stamped before tick 0): not a sample
            return None
        self.online.accept(session, seq, t_send, t_sample, values)
        return None

    def _poll_console(self, chunk, t: float, i: int) -> None:
        if self.console is not None:  # reads the status every 0.1 s, prints off the tick
            # lockstep: every 0.1 s of its simulated time (tick i), however fast it runs
            now = i * self.dt if self.lockstep else None
            self._console_at = (chunk, t, now)
            self.console.poll(lambda: self._status(chunk, t), now=now)

    def _status(self, chunk, t: float):
        """The console's status of this tick (what the compiled wait fed, counted first)."""
        w = self._waiter or self._lock_waiter
        if w is not None:
            w.sync()
        return self.console.status_of(self, chunk, t)

    def run(self, steps: int, stop=lambda: False) -> None:
        if self._waiter is not None:
            self._waiter.run(steps, stop)
        else:
            super().run(steps, stop)
        if self._console_at is not None:  # the last status is the run's end, not the last poll's
            chunk, t, now = self._console_at
            self.console.poll(lambda: self._status(chunk, t), force=True, now=now)

    def _estimate(self, i0: int, times: np.ndarray | float) -> None:
        if isinstance(times, float):  # one tick: nothing allocated (OnlineLocal.step_one)
            chunk = self.online.step_one(times, self._row_x)
            if self.console is not None:
                self._poll_console(chunk, times, i0)
            if self.estimates is not None:
                row = self._row
                row[0] = i0
                row[1] = times if not self.lockstep else i0 * self.dt
                row[2] = chunk.valid[0]
                row[3] = chunk.age[0]
                row[4:4 + self.n] = self._q_ref
                self.estimates.add(row)
            if self.logger is None:
                return
            self._log_one(i0, chunk)
            return
        else:
            chunk = self.online.step(times)
            m = len(times)
            self._poll_console(chunk, float(times[-1]), i0 + m - 1)
            if self.estimates is not None:
                self._add_rows(i0, times, chunk)
        if self.logger is not None:
            self._close_block()
            self._log_parts.append((chunk, (i0 + np.arange(m)) * self.dt,
                                    np.tile(self._q_ref, (m, 1))))
            self._log_rows += m
            self._log_link(i0 + m - 1)

    def _log_link(self, k: int) -> None:
        """A link that went down or came back at tick ``k``, to the logger; the rows so far
        to it once there are :data:`LOG_ROWS`."""
        down = self.online.link_down
        if down != self._was_down:
            self.logger.link_event(float(k * self.dt), down, self.online.max_age * self.dt)
            self._was_down = down
        if self._log_rows >= LOG_ROWS:
            self._flush_log()

    def _log_fast(self, lg: np.ndarray, m: int, k: int) -> None:
        """The rows of ``m`` ticks the compiled wait stepped (local/tickloop.py), the last
        tick ``k``: a copy of its logger rows ``lg``, made a chunk on the logging thread
        (:func:`_logged`).  Scattered into the block's columns here, with the hand-over
        every 50 ticks, they held the tick thread 67 µs a call and 0.38 ms (p99 0.53) a
        hand-over (medians, wall time, ``ideal``'s four methods with ``--save``, 21 Dec)."""
        if m:
            self._close_block()
            self._log_parts.append((lg[:m].copy(), None, None))
            self._log_rows += m
        self._log_link(k)

    def _new_block(self, c) -> dict:
        """The logger's block of one-tick rows, shaped as the chunk ``c``'s arrays."""
        def rows(a):
            return np.empty((LOG_ROWS, *a.shape[1:]), a.dtype)
        self._blk = {
            "valid": rows(c.valid), "q_d": rows(c.q_d), "qd_d": rows(c.qd_d),
            "eta_d": rows(c.eta_d), "age": rows(c.age),
            "x1": {m: rows(v) for m, v in c.x1.items()},
            "x2": {m: rows(v) for m, v in c.x2.items()},
            "params": {m: rows(v) for m, v in c.params.items()},
            "t": np.empty(LOG_ROWS), "ref": np.empty((LOG_ROWS, self.n))}
        self._blk_n = 0
        return self._blk

    def _log_one(self, k: int, c) -> None:
        """One tick's chunk into the logger's block (its rows handed over whole), as
        remote/live.py's ``_log_fused`` does: a copy of each of the chunk's arrays a tick,
        concatenated every 50 ticks, was a third of the tick thread's time holding the
        GIL with ``--save`` (py-spy --gil, ``ideal``, 21 Dec)."""
        b = self._blk
        if b is not None and b["params"].keys() != c.params.keys():
            self._close_block()  # a method's parameters came or went: a block of their own
            b = None
        if b is None:
            b = self._new_block(c)
        j = self._blk_n
        for f in ("valid", "q_d", "qd_d", "eta_d", "age"):
            b[f][j] = getattr(c, f)[0]
        for f in ("x1", "x2", "params"):
            src = getattr(c, f)
            for m, v in b[f].items():
                v[j] = src[m][0]
        b["t"][j] = k * self.dt  # (k + np.arange(1)) * dt's float
        b["ref"][j] = self._q_ref
        self._blk_n = j + 1
        self._log_rows += 1
        self._log_link(k)

    def _add_rows(self, i0: int, times: np.ndarray, chunk) -> None:
        """A catch-up chunk's rows of the estimates file: :func:`estimate_row` of each,
        built as one block."""
        m, n = len(times), self.n
        rows = np.empty((m, self.estimates.width))
        rows[:, 0] = i0 + np.arange(m)
        rows[:, 1] = times if not self.lockstep else (i0 + np.arange(m)) * self.dt
        rows[:, 2] = chunk.valid
        rows[:, 3] = chunk.age
        rows[:, 4:4 + n] = self._q_ref
        at = 4 + n
        for meth in self.online.methods:
            rows[:, at:at + n] = chunk.x1[meth]
            rows[:, at + n:at + 2 * n] = chunk.x2[meth]
            at += 2 * n
        self.estimates.add_rows(rows)

    def _close_block(self) -> None:
        """The logger's block so far as a LocalChunk of _log_parts (a new block next)."""
        j, b = self._blk_n, self._blk
        if b is not None and j:
            from telerecon.local.pipeline import LocalChunk

            self._log_parts.append((LocalChunk(
                valid=b["valid"][:j], q_d=b["q_d"][:j], qd_d=b["qd_d"][:j],
                eta_d=b["eta_d"][:j], age=b["age"][:j],
                x1={m: v[:j] for m, v in b["x1"].items()},
                x2={m: v[:j] for m, v in b["x2"].items()},
                params={m: v[:j] for m, v in b["params"].items()}), b["t"][:j], b["ref"][:j]))
        self._blk, self._blk_n = None, 0

    def _flush_log(self) -> None:
        """The rows so far to the logger, as parts: the logging thread joins them
        (:func:`_logged`), the tick thread only hands them over."""
        self._close_block()
        if self._log_parts:
            parts, self._log_parts, self._log_rows = self._log_parts, [], 0
            c, t, _ = parts[0]
            start = int(round((c[0, 2] if t is None else t[0]) / self.dt))
            m = sum(len(c) if t is None else len(t) for c, t, _ in parts)
            # the operator's commands are shown (what the scenario commands is remote/q_ref)
            self.logger.on_local_parts(start, m, functools.partial(
                _logged, parts, self.n, tuple(self.online.methods), self.operator is not None))

    # ------------------------------------------------------------------ loops

    def _before_ticks(self, stop) -> None:
        self.online.epoch = self.epoch
        if self.sync is not None:
            # probes until tick 0 where there is time (live leads with it), one at least
            if not self._probe_clock(stop):
                self._ping()

    def _ticks(self, i: int, m: int, inbox: list) -> bool:
        self._command(i, i * self.dt, m)
        return self._after_command(i, m, inbox)

    def _after_command(self, i: int, m: int, inbox: list) -> bool:
        """The rest of ticks ``i ... i + m - 1`` once their command is sent: what came fed,
        the observers stepped; whether to go on."""
        for data, t4 in inbox:
            self._feed(data, t4)
        if m <= CATCH_UP_BY_TICKS:  # tick by tick: the chunk's numbers, cheaper for so few
            for k in range(i, i + m):
                self._estimate(k, self.epoch + k * self.dt)
        else:
            self._estimate(i, self.epoch + (i + np.arange(m)) * self.dt)
        return not (self.operator is not None and getattr(self.operator, "quit_requested",
                                                          False))

    def _probe_clock(self, stop) -> bool:
        """``--clock sync``: until tick 0, exchange commands (the reference at t = 0, what
        the remote holds anyway) for state replies every 10 ms (the remote answers
        commands before its tick 0 with the robot at rest, stamped before tick 0: those
        are never samples).  Returns whether there was time for one."""
        q_r, qd_r = self.base_ref(np.array([0.0]))
        nxt = rt.clock()
        sent = False
        while not stop():
            now = rt.clock()
            if now >= self.epoch - 2e-3:
                return sent
            if now >= nxt:
                sent = True
                rt.send(self.sock, wire.command(self.session, 0, rt.clock(), 0.0, q_r[0],
                                                qd_r[0]), self.peer)
                nxt = now + 0.01
            r, _, _ = select.select([self.sock], [], [], max(0.0, min(nxt, self.epoch - 2e-3)
                                                               - rt.clock()))
            if r:
                for data, t4 in rt.drain(self.sock):
                    self._feed(data, t4)

    def _run_lockstep(self, steps: int, stop) -> None:
        """Tick i when the link's TICK i has come, feeding what came before it (and only
        that: what came after waits for its own tick).  The commands go up to
        :data:`~telerecon.channel.relay.LOCKSTEP_WINDOW` ticks ahead (they follow the
        reference, not the estimates), so the three processes' waits overlap; with an
        operator, whose keys are read when a command is made, one at a time.  Where it can,
        the compiled loop runs it (local/tickloop.py ``Waiter.run_lockstep``)."""
        if self._lock_waiter is not None:
            self._lock_waiter.run_lockstep(steps, stop)
            return
        from collections import deque

        from telerecon.channel.relay import LOCKSTEP_WINDOW

        ahead = LOCKSTEP_WINDOW if self.operator is None else 0
        inbox: deque = deque()
        refs: deque = deque()  # the reference commanded at each tick sent, not yet estimated
        i = sent = 0
        while i < steps and not stop():
            while sent < steps and sent <= i + ahead:
                self._command(sent, sent * self.dt)
                refs.append(self._q_ref)
                sent += 1
            t0 = time.monotonic()
            done = False
            while not done and not stop():
                if not inbox:
                    r, _, _ = select.select([self.sock], [], [], 0.2)
                    if not r and time.monotonic() - t0 > LOCKSTEP_TIMEOUT_S:
                        raise rt.LiveError(f"lockstep: no TICK for step {i} from the link in "
                                           f"{LOCKSTEP_TIMEOUT_S:g} s")
                    inbox.extend(rt.drain(self.sock))
                while inbox and not done:
                    p = self._feed(*inbox.popleft())
                    if p is not None and p.kind == wire.TICK and p.seq == i:
                        done = True
            if not done:
                break
            self._q_ref = refs.popleft()
            self._estimate(i, float(i * self.dt))
            self.ticks.ticks += 1
            i += 1

    @property
    def files(self) -> tuple:
        return (self.estimates, self.rx_log)

    def stats(self) -> dict:
        rx = self.online.stats.to_dict(self.dt)
        out = {"process": "local", **self.ticks.to_dict(), "commands_sent": self.commands_sent,
               "packets_received": rx["packets"], "malformed_dropped": rx["malformed_dropped"],
               "receive": rx, "latency": self.latency.summary_ms()}
        if self.operator is not None:
            op = self.operator
            out["operator"] = {"offsets": [float(x) for x in op.offsets],
                               "selected": int(op.selected), "keys": int(op.keys_read),
                               "quit": bool(op.quit_requested)}
        if self.sync is not None:
            out["clock"] = {"offset_s": self.sync.offset, "delay_s": self.sync.delay,
                            "exchanges": self.sync.samples, "rejected": self.sync.rejected,
                            "probe_replies": self.probes}
        return out

    def write_meta(self, path: str) -> None:
        with open(path, "w") as f:
            json.dump({"epoch": self.epoch, "dt": self.dt, "n": self.n,
                       "methods": self.online.methods,
                       "offset": self.online.offset,
                       "columns": estimate_columns(self.online.methods)}, f)


def _logged(parts: list, n: int, methods: tuple[str, ...], with_ref: bool
            ) -> tuple[np.ndarray, LocalChunk, np.ndarray | None]:
    """On the logging thread: a node's parts (``LocalNode._log_parts``) as one chunk, its
    times and (``with_ref``) the commands sent.  A block of the compiled wait's rows
    (local/tickloop.py :func:`log_columns`: valid, age, t, the received block, q_ref,
    then each method's x1, x2) becomes the chunk its ticks' Python would have made."""
    from telerecon.local.pipeline import LocalChunk

    chunks, ts, refs = [], [], []
    for c, t, ref in parts:
        if t is None:
            r = c
            at = 3 + 5 * n
            x1, x2 = {}, {}
            for meth in methods:
                x1[meth] = r[:, at:at + n]
                x2[meth] = r[:, at + n:at + 2 * n]
                at += 2 * n
            c = LocalChunk(valid=r[:, 0] != 0.0, age=r[:, 1].astype(np.int64),
                           q_d=r[:, 3:3 + n], qd_d=r[:, 3 + n:3 + 2 * n],
                           eta_d=r[:, 3 + 2 * n:3 + 3 * n], x1=x1, x2=x2, params={})
            t, ref = r[:, 2], r[:, 3 + 4 * n:3 + 5 * n]
        chunks.append(c)
        ts.append(t)
        refs.append(ref)
    return (np.concatenate(ts), LocalChunk.concat(chunks),
            np.concatenate(refs) if with_ref else None)
