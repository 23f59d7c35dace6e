"""Logging off the tick: what a live process logs to Rerun leaves its tick thread at once.

A live node (``local/node.py``, ``remote/live.py``) hands its logger a chunk of
about 50 ticks at a time.  :class:`QueuedLogger` takes from it, on the tick
thread, only the kept rows (every ``log.every``-th sample, copies: a few
rows, tens of µs) and puts them on a bounded queue; a logging thread buffers
them and sends them with ``send_columns`` about once a second
(:class:`~telerecon.rrlog.RerunLogger` does the batching, as it always did).
The 3D arms' kinematics, the Arrow conversion and the sends all run there.

**Never a stall.** The queue holds :data:`CAPACITY` batches (about 12 s of a
1 kHz run: the logger is seconds behind before anything is lost).  A batch
that finds it full is dropped whole, counted, and the tick goes on: the
recording has a gap there, nothing else changes.  When the process ends the
logging thread sends what is queued, and the process says in its final JSON
(``"logging"``) and on stderr how many kept samples of how many it dropped.

:class:`BoundedWorker` is the queue and its thread, for any consumer (the
operator's console writes its lines through one too).
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading

#: ticks a live node hands its logger at once, one batch (about 50 ms at 1 kHz)
LOG_ROWS = 50
#: batches the logging queue holds (a node sends one per ~50 ticks: 12.8 s at 1 kHz)
CAPACITY = 256
#: the interpreter's switch interval in a live process that logs (s; Python's default is
#: 5 ms): when the logging thread holds the GIL, a tick thread that wakes waits this long
#: at most before the logging thread must hand it over
SWITCH_INTERVAL_S = 2e-4
_STOP = object()


def kept_count(every: int, start: int, m: int) -> int:
    """How many of the ticks ``start`` ... ``start + m - 1`` of a live side the logger
    keeps (the multiples of ``every``, ``log.every``: :meth:`RerunLogger._select
    <telerecon.rrlog.RerunLogger._select>`), counted before the rows exist."""
    return (start + m - 1) // every - (start - 1) // every


class BoundedWorker:
    """A daemon thread that calls ``handle(item)`` for each item :meth:`put` on a queue of
    ``capacity`` items; :meth:`put` never blocks: an item that finds the queue full is
    refused (False).  An exception in ``handle`` stops the handling (kept in ``error``);
    the items after it are counted in ``lost``."""

    def __init__(self, handle, capacity: int, name: str) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.handle = handle
        self.capacity = capacity
        self.error: BaseException | None = None
        self.lost = 0
        self.high_water = 0  #: the most items ever waiting
        self._q: queue.Queue = queue.Queue(capacity)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()
        self._closed = False

    def put(self, item) -> bool:
        """Queue ``item`` for the thread; False (and nothing queued) when the queue is full."""
        if self._closed:
            return False
        try:
            self._q.put_nowait(item)
        except queue.Full:
            return False
        n = self._q.qsize()
        if n > self.high_water:
            self.high_water = n
        return True

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is _STOP:
                return
            if self.error is not None:
                self.lost += 1
                continue
            try:
                self.handle(item)
            except BaseException as e:  # noqa: BLE001 - reported by close()'s caller
                self.error = e

    def close(self, timeout: float | None = 60.0) -> bool:
        """Let the thread handle what is queued, then end it; False if it did not end in
        ``timeout`` s (it is a daemon: it dies with the process)."""
        if not self._closed:
            self._closed = True
            with contextlib.suppress(queue.Full):
                self._q.put(_STOP, timeout=timeout)
        self._thread.join(timeout)
        return not self._thread.is_alive()


class HandOvers:
    """The counts of a logger that hands a live node's batches to a worker that logs them
    (:class:`QueuedLogger`: a thread; :class:`telerecon.logproc.ProcessLogger`: a
    process), and the ``"logging"`` statistics and stderr line made of them.

    Counted, in kept samples (the rows the recording would have had): ``offered``
    and ``dropped``; ``batches`` and ``batches_dropped`` in batches; link events
    dropped in ``events_dropped``.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.offered = self.dropped = 0
        self.batches = self.batches_dropped = 0
        self.events_dropped = 0

    def _counted(self, kept: int, queued: bool) -> bool:
        """A batch of ``kept`` kept samples counted, ``queued`` or dropped; ``queued``."""
        self.batches += 1
        self.offered += kept
        if not queued:
            self.batches_dropped += 1
            self.dropped += kept
        return queued

    def _event_counted(self, queued: bool) -> bool:
        self.events_dropped += not queued
        return queued

    def _stats(self, high_water: int, lost_after_error: int, batches_dropped: int = 0,
               samples_dropped: int = 0, events_dropped: int = 0) -> dict:
        """The statistics, with what was dropped beyond this object's counts (a logging
        process's own) added."""
        dropped = self.dropped + samples_dropped
        return {"queue_capacity": self.capacity, "queue_high_water": high_water,
                "batches": self.batches,
                "batches_dropped": self.batches_dropped + batches_dropped,
                "samples": self.offered, "samples_dropped": dropped,
                "dropped_fraction": round(dropped / self.offered, 6) if self.offered else 0.0,
                "events_dropped": self.events_dropped + events_dropped,
                "lost_after_error": lost_after_error}

    def stats(self) -> dict:
        """What the process's final JSON says under ``"logging"``."""
        raise NotImplementedError

    def report(self, who: str) -> str | None:
        """The stderr line at the end when the recording misses samples (None: it has all)."""
        return drop_note(f"telerecon {who}", self.stats())


class QueuedLogger(HandOvers):
    """A :class:`~telerecon.rrlog.RerunLogger` for a live node, fed off its tick thread.

    The node calls what it calls on a RerunLogger (``on_remote``, ``on_local``,
    ``link_event``, ``flush``, ``logs``); see the module's text.  ``on_remote``
    and ``on_local`` return whether the chunk's rows were queued (False: dropped);
    what is dropped is counted (:class:`HandOvers`).
    """

    def __init__(self, logger, capacity: int = CAPACITY) -> None:
        super().__init__(capacity)
        self.logger = logger
        self.logs = logger.logs
        self._worker = BoundedWorker(self._handle, capacity, "telerecon-rerun-log")
        self._closed = False

    def _handle(self, item) -> None:
        kind, x = item
        if kind == "rows":
            self.logger.take(x)
        elif kind == "remote":
            start, build = x
            self.logger.take(self.logger.remote_rows(start, build()))
        elif kind == "local":
            self.logger.take(self.logger.local_rows(*x()))
        else:
            self.logger.link_event(*x)

    def warm(self, side: str, q) -> None:
        """Load the kernels the logging thread's first hand-over of ``side``'s rows
        (joint angles like ``q``) would, before tick 0: the arm's kinematics, and the
        remote's plant (its energy)."""
        cl = self.logger.logs[0]
        cl.kin.points(q)
        if side == "remote":
            cl.plant.mass_matrix_batch(q)

    def _put_rows(self, kept) -> bool:
        if kept.rows is None and kept.event is None:
            return self._counted(kept.samples, True)  # nothing of this chunk is kept
        return self._counted(kept.samples, self._worker.put(("rows", kept)))

    def _put_parts(self, kind: str, start: int, m: int, x) -> bool:
        return self._counted(self.logger.kept_count(start, m), self._worker.put((kind, x)))

    def on_remote_parts(self, start: int, m: int, build) -> bool:
        """:meth:`on_remote` of the ``m`` ticks from ``start`` that ``build()`` joins into one
        chunk, on the logging thread: the tick thread only hands over the parts."""
        return self._put_parts("remote", start, m, (start, build))

    def on_local_parts(self, start: int, m: int, build) -> bool:
        """:meth:`on_local` of the ``m`` ticks from ``start`` whose ``(t, chunk, q_ref)``
        ``build()`` makes, on the logging thread."""
        return self._put_parts("local", start, m, build)

    def on_remote(self, start: int, remote) -> bool:
        return self._put_rows(self.logger.remote_rows(start, remote))

    def on_local(self, t, local, q_ref=None) -> bool:
        return self._put_rows(self.logger.local_rows(t, local, q_ref))

    def link_event(self, t: float, down: bool, max_age_s: float) -> bool:
        return self._event_counted(self._worker.put(("event", (t, down, max_age_s))))

    def flush(self) -> None:
        """At the end: the thread sends what is queued and stops; then the buffer is sent.
        An error the logging thread met is raised here."""
        if self._closed:
            return
        self._closed = True
        if not self._worker.close():
            print("telerecon: the Rerun logging thread did not finish in 60 s; what it "
                  "still held is not in the recording", file=sys.stderr)
            return
        if self._worker.error is not None:
            raise self._worker.error
        self.logger.flush()

    def stats(self) -> dict:
        """What the process's final JSON says under ``"logging"``."""
        return self._stats(self._worker.high_water, self._worker.lost)


def drop_note(who: str, stats: dict) -> str | None:
    """What ``who`` says on stderr when its logging thread dropped anything (``stats``:
    :meth:`HandOvers.stats`); None when the recording has everything."""
    if not (stats["samples_dropped"] or stats["events_dropped"]):
        return None
    return (f"{who}: the Rerun logger fell behind: dropped {stats['samples_dropped']} of "
            f"{stats['samples']} kept samples ({100 * stats['dropped_fraction']:.1f} %) and "
            f"{stats['events_dropped']} events from the recording; the run itself was not "
            "affected")


def off_the_tick(logger, capacity: int = CAPACITY) -> QueuedLogger | None:
    """A live process's logger on its own thread (None stays None), with the switch
    interval of :data:`SWITCH_INTERVAL_S`."""
    if logger is None:
        return None
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    return QueuedLogger(logger, capacity)
