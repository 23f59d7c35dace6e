"""A live process's Rerun logging in a process of its own, fed over a socket.

With ``--save`` or ``--connect`` a live node (``telerecon remote``, ``local``)
starts one child, ``python -m telerecon.logproc``, and talks to it over a
Unix socket pair.  The child owns the recording: it builds the
:class:`~telerecon.rrlog.RerunLogger` the node would have had, behind the
same bounded queue and logging thread (:class:`~telerecon.logthread.QueuedLogger`),
and does every part of logging: joining the node's parts into chunks, the 3D
arms' kinematics, the Arrow conversion, the sends, Rerun's file writer.  The
node's tick thread only queues what it hands over (the parts of ~50 ticks,
about once every 50 ms); a sender thread pickles it and writes it to the
socket while the tick sleeps.

Why a process and not the thread alone: a logging thread shares the node's
interpreter.  Its Python, its C calls and its garbage collector's passes (3 ms
each, several a second, measured in docs/PERFORMANCE.md) hold the GIL that a
tick which wakes must take; in a process they hold the child's.  The sender's
pickle holds it once a batch: 10 to 40 µs on a warm core, up to a few hundred on a
cold one.  The child also runs at a lower priority
(:data:`NICE`), so on a busy core the tick loops go first.

**Never a stall.**  The tick's side never waits: a batch that finds
``capacity`` batches queued in the parent (the child has stopped reading) is
dropped whole and counted, as one that finds the child's own queue full is;
the final JSON (``"logging"``) and stderr say how many kept samples of how
many were dropped, exactly as the thread did.

**Its life.**  The child ignores SIGINT and SIGTERM: its parent gets them,
stops, and closes the socket, and the child then sends what it holds, flushes
the recording and answers with its statistics.  A parent that dies without
closing (SIGKILL) closes the socket too: the child sees the end of its input,
flushes what it has and exits.  The parent waits for it at the end and kills
it if it has not ended in :data:`CLOSE_TIMEOUT_S`.

The messages are pickles, each after its length (4 bytes, little-endian):
the parent's and its own child's, never the network's.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys

import numpy as np

from telerecon.channel.realtime import LiveError
from telerecon.logthread import CAPACITY, SWITCH_INTERVAL_S, BoundedWorker, HandOvers, kept_count

#: the child's niceness: below the tick loops (0), so they go first on a busy core, but
#: not so low that a loaded machine starves it (19 would get 1.5 % of a core against one
#: busy process; 10 gets 10 %, and the logger needs about 2 %)
NICE = 10
#: how long the parent waits for the child to be built (it imports Rerun and MuJoCo)
READY_TIMEOUT_S = 120.0
#: how long the parent waits at the end for the child to send, flush and answer (its
#: logging thread has 60 s, the recording's flush 10)
CLOSE_TIMEOUT_S = 90.0
_LEN = struct.Struct("<I")


def _frame(obj) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _LEN.pack(len(data)) + data


def _read(sock: socket.socket):
    """The next message on a blocking ``sock``; None at the end of its input."""
    head = _exactly(sock, _LEN.size)
    if head is None:
        return None
    body = _exactly(sock, _LEN.unpack(head)[0])
    return None if body is None else pickle.loads(body)


def _exactly(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = sock.recv_into(view[got:])
        if k == 0:
            return None
        got += k
    return bytes(buf)


class ProcessLogger(HandOvers):
    """A live node's logger whose work runs in a child process (see the module's text).

    It has the calls a node makes on its logger (``on_remote_parts``,
    ``on_local_parts``, ``link_event``, ``warm``, ``flush``, ``stats``,
    ``report``); ``name`` is the side (``"remote"`` or ``"local"``), the other
    arguments are :func:`telerecon.live._part_logger`'s, which the child calls;
    ``capacity`` batches wait in the parent at most, for its sender thread (the child's
    queue holds :data:`~telerecon.logthread.CAPACITY`).  What is dropped is counted
    (:class:`~telerecon.logthread.HandOvers`), with the child's own drops.
    """

    def __init__(self, cfg, name: str, save: str | None, connect: str | None,
                 recording_id: str, blueprint_too: bool, capacity: int = CAPACITY) -> None:
        super().__init__(capacity)
        self.every = cfg.log.every
        self._lost = [0, 0]  # batches and kept samples queued but never sent (child gone)
        self._broken = False  # the child went away: everything after is dropped
        self._closed = False
        self._ready = False
        self._child: dict | None = None  # the child's statistics, from its answer
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        with theirs:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "telerecon.logproc", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL)  # stdout is the node's READY / JSON
        self._sock = mine
        save = os.path.abspath(save) if save else None
        mine.sendall(_frame((cfg, name, save, connect, recording_id, blueprint_too)))
        # the sender thread: it waits for what the tick queues (and may block on the
        # socket), after ready() the socket's only writer
        self._sender = BoundedWorker(self._send, capacity, "telerecon-log-send")
        # the sender pickles (tens of µs a batch): a tick that wakes gets the GIL soon
        sys.setswitchinterval(SWITCH_INTERVAL_S)

    def ready(self, timeout: float = READY_TIMEOUT_S) -> None:
        """Wait for the child to be built (its recording open, its kernels loaded); a
        child that failed is a :class:`LiveError` with its reason."""
        if self._ready:
            return
        self._sock.settimeout(timeout)
        late = False
        try:
            msg = _read(self._sock)
        except TimeoutError:
            msg, late = ("error", f"not ready in {timeout:g} s"), True
        if msg is None:
            msg = ("error", f"it exited with status {self._proc.wait()}")
        if msg[0] != "ready":
            self._end(kill=late)  # else it said why and is exiting
            raise LiveError(f"the Rerun logging process failed: {msg[1]}")
        self._sock.settimeout(None)  # the sender's: it may wait, the tick never does
        self._ready = True

    def warm(self, side: str, q: np.ndarray) -> None:
        """Nothing: the child warmed its kernels before it said it was ready."""

    # ------------------------------------------------------------------ the tick's side

    def _post(self, msg) -> bool:
        """Queue ``msg`` for the sender thread; False (nothing queued) when
        :attr:`capacity` batches wait already or the child is gone.  The tick thread does
        no more: a batch's pickle and send, done here, held a tick 0.3 to 1 ms (p50 /
        p99, ``ideal``'s four methods after a 50 ms sleep, 21 Dec)."""
        return not self._broken and self._sender.put(msg)

    def _send(self, msg) -> None:
        """The sender thread's: ``msg`` pickled and written to the child (it may block
        there: the tick's side only ever queues)."""
        if not self._broken:
            try:
                self._sock.sendall(_frame(msg), socket.MSG_NOSIGNAL)
                return
            except OSError:
                self._broken = True
        if msg[0] != "event":  # what was queued for a child that went away
            self._lost[0] += 1
            self._lost[1] += kept_count(self.every, msg[1], msg[2])

    def _parts(self, kind: str, start: int, m: int, build) -> bool:
        return self._counted(kept_count(self.every, start, m),
                             self._post((kind, start, m, build)))

    def on_remote_parts(self, start: int, m: int, build) -> bool:
        """The remote's ``m`` ticks from ``start`` that ``build()`` joins, in the child."""
        return self._parts("remote", start, m, build)

    def on_local_parts(self, start: int, m: int, build) -> bool:
        """The local side's ``m`` ticks from ``start`` whose ``(t, chunk, q_ref)``
        ``build()`` makes, in the child."""
        return self._parts("local", start, m, build)

    def link_event(self, t: float, down: bool, max_age_s: float) -> bool:
        return self._event_counted(self._post(("event", t, down, max_age_s)))

    # ------------------------------------------------------------------ the end

    def flush(self) -> None:
        """Send what is held, let the child finish the recording, and take its
        statistics.  A failure the child met, or the sender, is a :class:`LiveError`."""
        if self._closed:
            return
        self._closed = True
        msg = None
        sent = self._sender.close(CLOSE_TIMEOUT_S)  # what is queued written first
        if not self._broken and sent:
            try:
                self._sock.settimeout(CLOSE_TIMEOUT_S)
                self._sock.sendall(_frame(("close",)))
                msg = _read(self._sock)
                if msg is not None and msg[0] == "ready":  # ready() was never called
                    msg = _read(self._sock)
            except (OSError, pickle.UnpicklingError, EOFError):
                msg = None
        status = self._end(kill=msg is None)
        if msg is not None and msg[0] == "error":
            # only when ready() was not called: the node failed first, and its error is
            # the one to say
            return
        if msg is None:
            print(f"telerecon: the Rerun logging process ended early (exit status {status});"
                  " the recording misses what it had not written", file=sys.stderr)
            return
        self._child = msg[1]
        if msg[2] is not None:
            raise LiveError(f"the Rerun logging process failed: {msg[2]}")
        if self._sender.error is not None:
            e = self._sender.error
            raise LiveError(f"a batch could not be sent to the Rerun logging process: "
                            f"{type(e).__name__}: {e}")

    def _end(self, kill: bool) -> int | None:
        """Close the socket and reap the child (killed first if ``kill`` or if it does
        not end in :data:`CLOSE_TIMEOUT_S`); its exit status."""
        self._closed = True
        self._sock.close()
        if kill:
            with contextlib.suppress(ProcessLookupError):
                self._proc.kill()
        try:
            return self._proc.wait(CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            return self._proc.wait()

    def stats(self) -> dict:
        """What the process's final JSON says under ``"logging"``: the parent's drops and
        the child's together."""
        c = self._child or {}
        return self._stats(max(self._sender.high_water, c.get("queue_high_water", 0)),
                           self._sender.lost + c.get("lost_after_error", 0),
                           batches_dropped=self._lost[0] + c.get("batches_dropped", 0),
                           samples_dropped=self._lost[1] + c.get("samples_dropped", 0),
                           events_dropped=c.get("events_dropped", 0))


# ---------------------------------------------------------------------- the child


def _child(fd: int) -> int:
    """The child's life: build the logger, say ready, log what comes, finish, answer."""
    for sig in (signal.SIGINT, signal.SIGTERM):  # the parent's to act on; it closes us
        signal.signal(sig, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(NICE)
    sock = socket.socket(fileno=fd)
    init = _read(sock)
    if init is None:
        return 0
    cfg, name, save, connect, recording_id, blueprint_too = init
    try:
        from telerecon.live import _finish_logger, _part_logger

        logger, rec = _part_logger(cfg, name, save, connect, recording_id, blueprint_too)
        logger.warm(name, np.zeros((2, len(logger.logs[0].joints))))
    except Exception as e:  # noqa: BLE001 - the parent says it, in one line
        with contextlib.suppress(OSError):
            sock.sendall(_frame(("error", f"{type(e).__name__}: {e}")))
        return 2
    sock.sendall(_frame(("ready",)))
    calls = {"remote": logger.on_remote_parts, "local": logger.on_local_parts,
             "event": logger.link_event}
    while True:
        msg = _read(sock)
        if msg is None or msg[0] == "close":
            break
        calls[msg[0]](*msg[1:])
    error = None
    try:
        _finish_logger(logger, rec)
    except Exception as e:  # noqa: BLE001
        error = f"{type(e).__name__}: {e}"
    with contextlib.suppress(OSError):
        sock.sendall(_frame(("stats", logger.stats(), error)))
    return 0


if __name__ == "__main__":
    sys.exit(_child(int(sys.argv[1])))
