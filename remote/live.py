"""The remote side live: plant and SMDO at wall-clock rate, state packets out, commands in.

``telerecon remote`` runs :class:`RemoteNode`.  Each tick (one ``sim.dt``) it

1. reads every command datagram that has arrived and keeps the newest (by its
   send time, so a restarted local side is newer whatever its sequence);
2. steps the plant under the newest command, holding the last one; before the
   first, the scenario's reference at t = 0 (what the simulated forward link
   holds);
3. sends a state packet (every tick, or every ``1 / (channel.rate dt)``): its
   tick, the sample's time stamp ``epoch + k dt`` on this clock, q, q̇, η̂, τ̂,
   and the echo of the newest command's send and receive times (the clock
   exchange of ``--clock sync``).

A late tick is not dropped: the ticks that are due run as one chunk, each
sample with its own stamp, so the plant never drifts from the wall clock.

In lockstep (``--lockstep``) there is no wall clock: tick k runs when the
relay says (a TICK datagram) that everything due at step k has been
delivered, and the numbers equal the simulated run's bit for bit.
"""

from __future__ import annotations

import functools
import json
import math
import struct
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.channel.libc import aligned, sockaddr
from telerecon.logthread import LOG_ROWS
from telerecon.remote.pipeline import RemoteChunk, RemotePipeline, sent_reference

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config

#: the columns of the truth file, per joint where marked [n]
TRUTH_COLUMNS = ("tick", "t_sample", "q[n]", "qd[n]", "tau[n]", "tau_hat[n]", "q_ref[n]",
                 "eta_hat[n]")


#: the truth file's schema: the scoring reads its columns by these names
TRUTH = rt.RowSchema(TRUTH_COLUMNS)


def truth_width(n: int) -> int:
    return TRUTH.width(n)


def truth_row(k: int, t_sample: float, c: RemoteChunk, j: int) -> np.ndarray:
    """Tick ``k``'s row of the truth file (row ``j`` of chunk ``c``), in :data:`TRUTH`'s order."""
    return np.concatenate([[k, t_sample], c.q[j], c.qd[j], c.tau[j], c.tau_hat[j], c.q_ref[j],
                           c.eta_hat[j]])


class RemoteNode(rt.Node):
    """The remote process.

    Parameters
    ----------
    cfg : Config
    listen, peer : (host, port)
        Where commands arrive; where state packets go.
    epoch : float, optional
        Clock time of tick 0 (s, ``time.monotonic``); default: when :meth:`run` starts.
    lockstep : bool
        Advance on the relay's TICKs instead of the wall clock.
    truth : str, optional
        Write every tick's true state here (the metrics' ground truth; the
        local side never reads it).
    clock_offset : float
        Added to every time stamp this process writes (s): a test stands a
        second host's clock in with it.
    """

    def __init__(self, cfg: Config, listen: tuple[str, int], peer: tuple[str, int], *,
                 epoch: float | None = None, lockstep: bool = False, truth: str | None = None,
                 clock_offset: float = 0.0, logger=None, cmd_log: str | None = None) -> None:
        self.cfg = cfg
        self.dt = cfg.sim.dt
        self.n = len(cfg.sim.q0)
        self.pipe = RemotePipeline(cfg)
        self.sock = rt.udp_socket(*listen, "--listen")
        self.peer = peer
        self.lockstep = lockstep
        self.epoch = epoch
        self.offset = clock_offset
        self.session = rt.session_id()
        q0, qd0 = sent_reference(cfg)(np.zeros(1))
        self.ref0 = (q0[0], qd0[0])  # held until the first command arrives
        self.cmd: tuple[np.ndarray, np.ndarray] | None = None
        self.cmd_t1 = 0.0  # newest command's send time (local clock)
        self.cmd_t2 = 0.0  # when it arrived (this clock)
        self.cmd_seq = -1
        self._cmd_seq_f = -1.0
        fwd = cfg.channel.forward
        # the simulated forward packet link falls back to the first reference when its
        # newest command is older than this many steps; so does the live remote
        self.cmd_max_age = (None if fwd.is_constant
                            else fwd.link_model(self.dt).default_max_age(self.dt) * 10)
        self.period = max(cfg.channel.link_model(self.dt).period, 1)
        self.truth = rt.RowFile(truth, truth_width(self.n)) if truth else None
        self.cmd_log = rt.RowFile(cmd_log, rt.RX_LOG.width(self.n)) if cmd_log else None
        self.logger = logger
        self.ticks = rt.TickStats()
        self.commands = 0
        self.malformed = dict.fromkeys(wire.REASONS, 0)
        self.sent = 0
        self.probes = 0  # clock probes answered before tick 0
        self._log_parts: list[RemoteChunk] = []
        self._log_rows = 0
        self._blk = None  # the fused ticks' rows for the logger (LOG_ROWS of them)
        self._blk_t = None
        self._blk_n = 0
        # the one-tick path: the pipeline's own buffers, the truth row written in place
        self._one = self.pipe.one_tick
        self._truth_row = np.zeros(self.truth.width) if self.truth is not None else None
        self._setup_fast()

    def _setup_fast(self) -> None:
        """The fused tick's buffers (:class:`~telerecon.remote.pipeline.FusedTick`): the
        state datagram, sent as it lies, its payload written by the tick's kernel; the
        newest command copied in place; the commands' and TICKs' checks by one ``struct``."""
        n = self.n
        size = wire.size(wire.STATE, n)
        # the payload (offset 28) 8-aligned: the kernel writes float64 straight into it
        raw = np.zeros(size + 8, np.uint8)
        at = (-(raw.ctypes.data + wire.HEADER_SIZE)) % 8
        self._dgram = dg = raw[at:at + size]
        wire.HEADER.pack_into(dg, 0, wire.MAGIC, wire.VERSION, wire.STATE, n,
                              self.session & 0xFFFFFFFF, 0, 0.0)
        self._dg_seq = dg[12:20].view("<u8")
        self._dg_tsend = dg[20:28].view("<f8")
        payload = dg[wire.HEADER_SIZE:].view("<f8")
        self._fused = self.pipe.fused_tick(payload) if self._one else None
        self._no_truth = np.zeros((1, 1))
        # the reference in force as one (q_r, qd_r) row: ref0 until a command, then the
        # newest command's, whose datagram is copied whole into _cmd_raw (q_r at offset 36)
        self._ref0v = np.concatenate(self.ref0)
        csize = wire.size(wire.COMMAND, n)
        raw = np.zeros(csize + 8, np.uint8)
        at = (-(raw.ctypes.data + wire.HEADER_SIZE + 8)) % 8
        self._cmd_arr = raw[at:at + csize]
        self._cmd_raw = memoryview(self._cmd_arr)
        self._refc = raw[at + wire.HEADER_SIZE + 8:at + csize].view("<f8")
        self._cmd_size = csize
        self._cmd_unpack = struct.Struct(f"{wire.HEADER.format}{1 + 2 * n}d").unpack_from
        self._tick_size = wire.size(wire.TICK, 0)
        self._tick_struct = struct.Struct(f"{wire.HEADER.format}d")
        self._loop = self._setup_loop()

    def _setup_loop(self) -> _Loop | None:
        """The compiled tick loop (:func:`telerecon.remote.tick.remote_loop`), or None where
        it cannot run: no fused tick, not Linux, a libc function or the peer's address
        form not found."""
        if self._fused is None or not sys.platform.startswith("linux"):
            return None
        from telerecon.channel.libc import libc_address
        from telerecon.remote import tick

        fn = [libc_address(name) for name in tick.LIBC]
        addr = sockaddr(*self.peer)
        if None in fn or addr is None:
            return None
        return _Loop(self, np.array(fn, np.int64), addr)

    def _warm_up(self) -> None:
        """Run every compiled path once on a throwaway copy, before tick 0.

        numba loads its cached machine code on a function's first call (tens
        to hundreds of ms): done here, it does not land in the first ticks.
        """
        scratch = RemotePipeline(self.cfg)
        c = scratch.step(2, (np.tile(self.ref0[0], (2, 1)), np.tile(self.ref0[1], (2, 1))))
        if scratch.one_tick:
            scratch.step_one(*self.ref0)  # the one-tick path's first call, off the clock
        wire.decode(wire.state(0, 0, 0.0, 0.0, 0.0, 0.0, -1, c.q[0], c.qd[0], c.eta_hat[0],
                               c.tau_hat[0]), self.n, (wire.STATE,))
        if self._loop is not None:
            self._loop.warm()
        if self.logger is not None:
            self.logger.warm("remote", c.q)

    def now(self) -> float:
        return rt.clock() + self.offset

    # ------------------------------------------------------------------ input

    def _take(self, data: bytes, t_rx: float) -> tuple[int, int] | None:
        """Take one datagram: its (kind, seq), or None when it is malformed (counted).

        A well-formed COMMAND (and, in lockstep, TICK) is checked by one ``struct``
        unpack and a sum (finite exactly when every value is, unless it overflows); any
        datagram that does not pass goes through :func:`wire.decode`, which finds and
        counts its reason, so what is taken and what is counted are decode's.
        """
        size = len(data)
        if size == self._cmd_size:
            v = self._cmd_unpack(data)
            if v[0] == wire.MAGIC and v[1] == wire.VERSION and v[2] == wire.COMMAND and \
                    v[3] == self.n:
                x = v[6] + sum(v[7:])
                if x - x == 0.0:
                    self._command(data, v[5], v[6], t_rx)
                    return wire.COMMAND, v[5]
        elif size == self._tick_size and self.lockstep:
            v = self._tick_struct.unpack_from(data)
            if v[0] == wire.MAGIC and v[1] == wire.VERSION and v[2] == wire.TICK and \
                    v[3] == 0 and math.isfinite(v[6]) and math.isfinite(v[7]):
                return wire.TICK, v[5]
        # a TICK is the lockstep relay's; in real time it is counted and dropped
        p = wire.decode(data, self.n, (wire.COMMAND, wire.TICK) if self.lockstep
                        else (wire.COMMAND,))
        if isinstance(p, str):
            self.malformed[p] += 1
            return None
        if p.kind == wire.COMMAND:
            self._command(data, p.seq, p.t_send, t_rx)
        return p.kind, p.seq

    def _command(self, data: bytes, seq: int, t_send: float, t_rx: float) -> None:
        """A valid COMMAND: counted, logged, and in force if it is the newest."""
        self.commands += 1
        t_rx += self.offset
        if self.cmd_log is not None:
            self.cmd_log.add((seq, t_send, t_rx))
        if self.cmd is None or t_send > self.cmd_t1:
            self._cmd_raw[:] = data  # _refc is its (q_r, qd_r)
            if self.cmd is None:
                self.cmd = (self._refc[:self.n], self._refc[self.n:])
            self.cmd_t1, self.cmd_t2, self.cmd_seq = t_send, t_rx, seq
            self._cmd_seq_f = float(seq)  # as the datagram carries it (a uint64 may not fit)

    def _commanded(self, t_tick: float) -> bool:
        """Whether a command is in force at ``t_tick``: one came, not older than
        ``cmd_max_age`` ticks."""
        return self.cmd is not None and (
            self.cmd_max_age is None
            or round((t_tick - self.cmd_t1) / self.dt) <= self.cmd_max_age)

    def _reference(self, t_tick: float) -> tuple[np.ndarray, np.ndarray]:
        return self.cmd if self._commanded(t_tick) else self.ref0

    def _reference_row(self, t_tick: float) -> np.ndarray:
        """:meth:`_reference` as one (q_r, qd_r) row (2 n,)."""
        return self._refc if self._commanded(t_tick) else self._ref0v

    def _run_fused(self, k: int, t_tick: float, ref: np.ndarray) -> None:
        """One tick under ``ref`` (:meth:`_reference_row`) in one compiled call
        (FusedTick): plant, SMDO, the datagram's payload and the truth row written in
        place; then the datagram is sent as it lies."""
        f, tf = self._fused, self.truth
        if tf is None:
            f.run(ref, t_tick, self.cmd_t1, self.cmd_t2, self._cmd_seq_f, self._no_truth, -1)
        else:
            f.run(ref, t_tick, self.cmd_t1, self.cmd_t2, self._cmd_seq_f, tf.buf, tf.n)
            tf.n += 1  # RowFile.add's bookkeeping, the row already in its block
            if tf.n == len(tf.buf):
                tf.flush()
        if k % self.period == 0:
            self._dg_seq[0] = k
            self._dg_tsend[0] = self.now()
            rt.send(self.sock, self._dgram, self.peer)
            self.sent += 1
        if self.logger is not None:
            self._log_fused(f)

    def _log_fused(self, f) -> None:
        """The tick's row into the logger's block (50 rows, handed over whole)."""
        if self._blk is None:
            self._blk = np.empty((f.R.shape[0], LOG_ROWS, self.n))
            self._blk_t = np.empty(LOG_ROWS)
        j = self._blk_n
        self._blk[:, j] = f.R[:, 0]
        self._blk_t[j] = f.t[0]
        self._blk_n = j + 1
        self._log_rows += 1
        if self._log_rows >= LOG_ROWS:
            self._flush_log()

    def _close_block(self) -> None:
        """The logger's block so far as a RemoteChunk of _log_parts (a new block next)."""
        j = self._blk_n
        if j:
            from telerecon.remote import tick

            b = self._blk
            q, qd = b[tick.Q, :j], b[tick.QD, :j]
            self._log_parts.append(RemoteChunk(
                t=self._blk_t[:j], q=q, qd=qd, tau=b[tick.TAU, :j], q_ref=b[tick.Q_REF, :j],
                w=b[tick.W, :j], eta_hat=b[tick.ETA_HAT, :j], tau_hat=b[tick.TAU_HAT, :j],
                qd_hat=b[tick.QD_HAT, :j], q_m=q, qd_m=qd))
            self._blk, self._blk_n = None, 0

    # ------------------------------------------------------------------ ticks

    def _run_one(self, k: int, t_tick: float) -> None:
        """:meth:`_run_ticks` of one tick, with nothing allocated (RemotePipeline.step_one)."""
        q_r, qd_r = self._reference(t_tick)
        c = self.pipe.step_one(q_r, qd_r)
        if k % self.period == 0:
            rt.send(self.sock, wire.state(
                self.session, k, self.now(), t_tick, self.cmd_t1, self.cmd_t2,
                self.cmd_seq, c.q_m[0], c.qd_m[0], c.eta_hat[0], c.tau_hat[0]), self.peer)
            self.sent += 1
        if self.truth is not None:
            row, n = self._truth_row, self.n
            row[0], row[1] = k, t_tick
            for i, a in enumerate((c.q, c.qd, c.tau, c.tau_hat, c.q_ref, c.eta_hat)):
                row[2 + i * n: 2 + (i + 1) * n] = a[0]
            self.truth.add(row)
        if self.logger is not None:
            self._log_parts.append(RemoteChunk(**{f: v.copy() for f, v in c.arrays().items()}))
            self._log_rows += 1
            if self._log_rows >= LOG_ROWS:
                self._flush_log()

    def _run_ticks(self, k0: int, m: int, t_ticks: np.ndarray | float) -> None:
        """Step ``m`` ticks from ``k0`` under the command in force; send their samples."""
        if m == 1 and self._fused is not None:
            t = float(t_ticks) if isinstance(t_ticks, float) else float(t_ticks[0])
            self._run_fused(k0, t, self._reference_row(t))
            return
        if m == 1 and self._one:
            self._run_one(k0, float(t_ticks) if isinstance(t_ticks, float) else
                          float(t_ticks[0]))
            return
        if isinstance(t_ticks, float):
            t_ticks = np.array([t_ticks])
        q_r, qd_r = self._reference(float(t_ticks[0]))
        ref = (np.tile(q_r, (m, 1)), np.tile(qd_r, (m, 1)))
        c = self.pipe.step(m, ref)
        for j in range(m):
            k = k0 + j
            if k % self.period == 0:
                rt.send(self.sock, wire.state(
                    self.session, k, self.now(), float(t_ticks[j]), self.cmd_t1, self.cmd_t2,
                    self.cmd_seq, c.q_m[j], c.qd_m[j], c.eta_hat[j], c.tau_hat[j]), self.peer)
                self.sent += 1
            if self.truth is not None:
                self.truth.add(truth_row(k, t_ticks[j], c, j))
        if self.logger is not None:
            self._close_block()
            self._log_parts.append(c)
            self._log_rows += m
            if self._log_rows >= LOG_ROWS:
                self._flush_log()

    def _flush_log(self) -> None:
        """The rows so far to the logger, as parts: the logging thread joins them and
        chooses the kept rows, the tick thread only hands them over (as the local side's,
        where doing both here held a tick 0.38 ms every 50 ticks)."""
        self._close_block()
        if self._log_parts:
            parts, self._log_parts, self._log_rows = self._log_parts, [], 0
            self.logger.on_remote_parts(int(round(parts[0].t[0] / self.dt)),
                                        sum(len(c.t) for c in parts),
                                        functools.partial(RemoteChunk.concat, parts))

    def _before_ticks(self, stop) -> None:
        self._answer_probes(stop)

    def run(self, steps: int, stop=lambda: False) -> None:
        if self._loop is None:
            super().run(steps, stop)
        elif self.lockstep:
            self._loop.lockstep(steps, stop)
        else:
            self._loop.real_time(steps, stop)

    def _ticks(self, k: int, m: int, inbox: list) -> bool:
        for data, t_rx in inbox:
            self._take(data, t_rx)
        if self._fused is not None:
            # a late tick's catch-up too: the fused tick m times under the command in
            # force at the first (as a chunk holds it), each with its own stamp; cheaper
            # than a chunk's arrays at any m a stall gives, and the same numbers
            base = self.epoch + self.offset
            ref = self._reference_row(base + k * self.dt)
            for j in range(k, k + m):
                self._run_fused(j, base + j * self.dt, ref)
            return True
        self._run_ticks(k, m, self.epoch + self.offset + k * self.dt if m == 1 else
                        self.epoch + self.offset + (k + np.arange(m)) * self.dt)
        return True

    def _answer_probes(self, stop) -> None:
        """Before tick 0: answer each command with a state packet of the robot at rest.

        The local side's ``--clock sync`` probes the clock before the run
        (its first commands are the reference at t = 0, which the remote holds
        anyway); these replies, stamped before tick 0, serve the clock
        exchange only: the local side never hands them to an observer.
        """
        q0 = np.asarray(self.cfg.sim.q0, dtype=float)
        qd0 = np.asarray(self.cfg.sim.qd0, dtype=float)
        z = np.zeros(self.n)
        import select

        while not stop():
            ahead = self.epoch - rt.clock()
            if ahead <= 2e-3:
                return
            r, _, _ = select.select([self.sock], [], [], ahead - 2e-3)
            if not r:
                continue
            for data, t_rx in rt.drain(self.sock):
                p = self._take(data, t_rx)
                if p is not None and p[0] == wire.COMMAND:
                    now = self.now()
                    rt.send(self.sock, wire.state(self.session, 0, now, now, self.cmd_t1,
                                                  self.cmd_t2, self.cmd_seq, q0, qd0, z, z),
                            self.peer)
                    self.probes += 1

    def _lockstep_tick(self, k: int) -> None:
        """Lockstep's tick k, begun by the relay's TICK k: then say it is done."""
        self._run_ticks(k, 1, float(k * self.dt))
        # the step's packets are out: tell the link this step is done (wire.tick's bytes,
        # by its struct)
        rt.send(self.sock, self._tick_struct.pack(wire.MAGIC, wire.VERSION, wire.TICK, 0,
                                                  self.session & 0xFFFFFFFF, k, k * self.dt,
                                                  0.0), self.peer)
        self.ticks.ticks += 1

    def _run_lockstep(self, steps: int, stop) -> None:
        import select

        k = 0
        idle = time.monotonic()
        while k < steps and not stop():
            r, _, _ = select.select([self.sock], [], [], 0.2)
            if not r:
                if time.monotonic() - idle > LOCKSTEP_TIMEOUT_S:
                    raise rt.LiveError(f"lockstep: no TICK for step {k} from the link in "
                                       f"{LOCKSTEP_TIMEOUT_S:g} s")
                continue
            for data, t_rx in rt.drain(self.sock):
                p = self._take(data, t_rx)
                if p is not None and p[0] == wire.TICK and p[1] == k:
                    self._lockstep_tick(k)
                    k += 1
                    idle = time.monotonic()

    @property
    def files(self) -> tuple:
        return (self.truth, self.cmd_log)

    def stats(self) -> dict:
        return {"process": "remote", **self.ticks.to_dict(), "state_packets_sent": self.sent,
                "commands_received": self.commands,
                "clock_probes_answered": self.probes,
                "malformed_dropped": sum(self.malformed.values()),
                "malformed": {k: v for k, v in self.malformed.items() if v},
                "session": self.session}

    def write_meta(self, path: str) -> None:
        with open(path, "w") as f:
            json.dump({"epoch": self.epoch, "dt": self.dt, "n": self.n,
                       "offset": self.offset, "columns": TRUTH_COLUMNS}, f)


#: a lockstep process gives up when the one before it in the chain is silent this long
LOCKSTEP_TIMEOUT_S = 20.0


class _Loop:
    """A RemoteNode's ticks in compiled calls (:func:`telerecon.remote.tick.remote_loop`):
    its state in two arrays (I, F), copied from the node before each call and back after
    it, so that what Python does between calls (a datagram to ``_take``, a file block to
    flush, the disturbance's next block, the clock shift's new reading) is the node's own
    code on the node's own state.  The same datagrams, truth, logs and counters as
    ``Node.run`` and ``_run_lockstep`` (tests/test_remote_loop.py)."""

    def __init__(self, node: RemoteNode, fn: np.ndarray, addr: np.ndarray) -> None:
        from telerecon.remote import tick
        from telerecon.remote.pipeline import W_ROWS

        self.node, self.tick = node, tick
        n = node.n
        f = node._fused
        twolink = f.kernel is tick.tick_twolink
        a = f.args
        mc, friction = (a[8], False) if twolink else (np.zeros(4), bool(a[8]))
        self.I = np.zeros(tick.I_SIZE, np.int64)
        self.F = np.zeros(tick.F_SIZE)
        self.L = np.zeros(1024)
        I = self.I
        I[tick.I_FD] = node.sock.fileno()
        I[tick.I_ADDRLEN] = len(addr)
        I[tick.I_PERIOD] = node.period
        I[tick.I_KIND] = 0 if twolink else 1
        I[tick.I_MAX_AGE] = -1 if node.cmd_max_age is None else node.cmd_max_age
        I[tick.I_LOCKSTEP] = int(node.lockstep)
        self.F[tick.F_DT] = node.dt
        self.F[tick.F_OFFSET] = node.offset
        self.F[tick.F_YIELD_S] = 0.1
        # a datagram read: its float64 from byte 20 (t_send) and its seq (byte 12) aligned
        self.rx = aligned(wire.MAX_DATAGRAM + 4, 20)  # + 4: whole float64 from byte 20
        ctrl = np.zeros(8, np.int64)  # rt.ANC_SIZE bytes
        iov = np.array([self.rx.ctypes.data, wire.MAX_DATAGRAM], np.int64)
        msg = np.array([0, 0, iov.ctypes.data, 1, ctrl.ctypes.data, 0, 0], np.int64)  # msghdr
        prefix = np.frombuffer(
            wire.HEADER.pack(wire.MAGIC, wire.VERSION, wire.COMMAND, n, 0, 0, 0.0)[:8]
            + wire.HEADER.pack(wire.MAGIC, wire.VERSION, wire.TICK, 0, 0, 0, 0.0)[:8],
            np.uint8).copy()
        tickdg = aligned(node._tick_size, 20)
        wire.HEADER.pack_into(tickdg, 0, wire.MAGIC, wire.VERSION, wire.TICK, 0,
                              node.session & 0xFFFFFFFF, 0, 0.0)
        self._files = node.truth, node.cmd_log
        no = np.zeros((1, 1))
        self.args = [fn, I, self.F, self.L, np.zeros(2, np.int64), msg, ctrl, self.rx,
                     self.rx[20:].view("<f8"), self.rx[12:20].view("<u8"), prefix,
                     node._cmd_arr, node._refc, node._ref0v,
                     (*a[:8], mc, friction, *a[9:]), node._dgram, node._dg_seq,
                     node._dg_tsend, addr, tickdg, tickdg[12:20].view("<u8"),
                     tickdg[20:].view("<f8"), no if node.truth is None else node.truth.buf,
                     no if node.cmd_log is None else node.cmd_log.buf, W_ROWS,
                     np.zeros((tick.ROWS, 1, n)), np.zeros(1)]
        self._blk_at = len(self.args) - 2  # the logger's block and its times, if it logs
        self._keep = (iov, msg)  # what msg points into

    def warm(self) -> None:
        """Load the loop's machine code (a call with no steps to run returns at once)."""
        I = self.I
        I[self.tick.I_K] = I[self.tick.I_STEPS] = 0
        self.tick.remote_loop(*self.args)

    # ------------------------------------------------------------------ node <-> loop

    def _call(self) -> int:
        """One call of the loop, with the node's state in and back out."""
        t, node, I, F = self.tick, self.node, self.I, self.F
        p = node.pipe.plant
        I[t.I_PLANT_K], I[t.I_WPOS] = p.k, p._wpos
        for i, rf in ((t.I_TRUTH_N, node.truth), (t.I_LOG_N, node.cmd_log)):
            if rf is not None:
                I[i] = rf.n
        I[t.I_SENT], I[t.I_COMMANDS] = node.sent, node.commands
        I[t.I_TICKS], I[t.I_MISSES] = node.ticks.ticks, node.ticks.deadline_misses
        I[t.I_HAVE_CMD] = node.cmd is not None
        I[t.I_CMD_SEQ] = np.uint64(node.cmd_seq & 0xFFFFFFFFFFFFFFFF).view(np.int64)
        F[t.F_T1], F[t.F_T2], F[t.F_SEQ_F] = node.cmd_t1, node.cmd_t2, node._cmd_seq_f
        sh = rt.monotonic_shift_ns
        I[t.I_SHIFT], F[t.F_SHIFT_NEXT] = sh.value, sh.next
        if node.logger is not None:  # _log_fused's block, a new one after each hand-over
            if node._blk is None:
                node._blk = np.empty((t.ROWS, LOG_ROWS, node.n))
                node._blk_t = np.empty(LOG_ROWS)
            self.args[self._blk_at], self.args[self._blk_at + 1] = node._blk, node._blk_t
            I[t.I_BLK_N] = node._blk_n
        why = t.remote_loop(*self.args)
        if node.logger is not None:
            node._blk_n = node._log_rows = int(I[t.I_BLK_N])
            if node._blk_n == LOG_ROWS:
                node._flush_log()
        p.k, p._wpos = int(I[t.I_PLANT_K]), int(I[t.I_WPOS])
        for i, rf in ((t.I_TRUTH_N, node.truth), (t.I_LOG_N, node.cmd_log)):
            if rf is not None:
                rf.n = int(I[i])
        node.sent, node.commands = int(I[t.I_SENT]), int(I[t.I_COMMANDS])
        node.ticks.ticks, node.ticks.deadline_misses = int(I[t.I_TICKS]), int(I[t.I_MISSES])
        if I[t.I_HAVE_CMD] and node.cmd is None:
            node.cmd = (node._refc[:node.n], node._refc[node.n:])
        if node.cmd is not None:
            node.cmd_seq = int(I[t.I_CMD_SEQ].view(np.uint64))
        node.cmd_t1, node.cmd_t2, node._cmd_seq_f = float(F[t.F_T1]), float(F[t.F_T2]), \
            float(F[t.F_SEQ_F])
        m = int(I[t.I_LATE_N])
        if m:
            late = node.ticks.lateness
            late.buffer().frombytes(self.L[:m].tobytes())
            if len(late.buffer()) >= rt.Histogram.PENDING:
                late.settle()
            I[t.I_LATE_N] = 0
        return why

    def _between(self, why: int):
        """What Python does for the loop: the (kind, seq) of a datagram handed to ``_take``
        (None: malformed, or no datagram)."""
        t, node = self.tick, self.node
        if why == t.R_DATAGRAM:
            return node._take(bytes(self.rx[:self.I[t.I_RX_LEN]]), float(self.F[t.F_RX_T]))
        if why == t.R_FILES:
            for rf in self._files:
                if rf is not None and rf.n == len(rf.buf):
                    rf.flush()
            if node.pipe.plant._wpos >= len(node.pipe.plant._wblock):
                node.pipe.plant.refill_disturbance()
        elif why == t.R_SHIFT:
            rt.monotonic_shift_ns()
        return None

    # ------------------------------------------------------------------ the two runs

    def real_time(self, steps: int, stop) -> None:
        """Node.run's ticks on the wall clock from ``epoch``."""
        t, node, I = self.tick, self.node, self.I
        node._start_ticks(stop)  # the loop keeps the Ticker's counts itself
        I[t.I_K], I[t.I_STEPS], I[t.I_PHASE] = 0, steps, t.PH_WAIT
        self.F[t.F_EPOCH] = node.epoch
        while not stop():
            why = self._call()
            if why == t.R_DONE:
                break
            self._between(why)

    def lockstep(self, steps: int, stop) -> None:
        """``_run_lockstep``'s steps, each on the relay's TICK."""
        t, node, I = self.tick, self.node, self.I
        I[t.I_K], I[t.I_STEPS] = 0, steps
        idle, k = time.monotonic(), 0
        while not stop():
            why = self._call()
            if why == t.R_DONE:
                break
            p = self._between(why)
            if p is not None and p[0] == wire.TICK and p[1] == I[t.I_K]:
                node._lockstep_tick(int(I[t.I_K]))  # a TICK only wire.decode took
                I[t.I_K] += 1
            if I[t.I_K] != k:
                idle, k = time.monotonic(), int(I[t.I_K])
            elif why == t.R_YIELD and time.monotonic() - idle > LOCKSTEP_TIMEOUT_S:
                raise rt.LiveError(f"lockstep: no TICK for step {k} from the link in "
                                   f"{LOCKSTEP_TIMEOUT_S:g} s")
