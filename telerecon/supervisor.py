"""Child processes: starting, watching and stopping them, and dying with their parent.

The parent's side: :class:`Supervisor` starts :class:`Child` processes, each
in a process group (a session) of its own, and on every way out of its
``with`` block (a return, an error, Ctrl-C) ends every one still running:
SIGTERM, then SIGKILL of its whole group after a grace period.  A parent
killed outright (SIGKILL) runs no cleanup, so each child also asks the kernel
for a signal when its parent dies (:func:`die_with_parent`).

The control protocol between them (``--control``): a child prints ``READY``
on stdout once it is built and bound, waits for a line ``GO <epoch>`` (on
stdin, or on a pipe of its own) and, when it ends, prints its statistics as
one JSON line.  :func:`handshake` and :class:`Stop` are the child's side.

``die_with_parent`` is this package's one way of tying a process to its
parent: the live processes, the served Rerun viewer (:mod:`telerecon.sinks`)
and the sweep's pool workers (:mod:`telerecon.sweeps`) all use it.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import signal
import subprocess
import sys
import time

#: prctl(2)'s option: the signal a process gets when its parent dies
PR_SET_PDEATHSIG = 1


def _lookup_prctl():
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        return ctypes.CDLL(None, use_errno=True).prctl
    return None


# looked up at import, before any fork: a child between fork and exec should do no more
_PRCTL = _lookup_prctl() if sys.platform.startswith("linux") else None


def die_with_parent(parent: int, sig: int = signal.SIGTERM) -> None:  # pragma: no cover
    """In a child of ``parent`` (before exec, or a pool worker's initializer): get ``sig``
    when the parent dies, even by SIGKILL (Linux: ``PR_SET_PDEATHSIG``; elsewhere the OS
    cannot, and this only checks), and exit at once if the parent is gone already (it died
    before the kernel was told: the child was re-parented, so ``getppid`` changed)."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, sig, 0, 0, 0)
    if os.getppid() != parent:
        os._exit(1)


def dies_with_this_process(sig: int = signal.SIGTERM):
    """A ``preexec_fn`` for :class:`subprocess.Popen`: the child gets ``sig`` when this
    process dies.  None where the OS cannot do it (no hook between fork and exec at all)."""
    if _PRCTL is None:
        return None
    return functools.partial(die_with_parent, os.getpid(), sig)


# ---------------------------------------------------------------------- the parent's side


def _error(message: str) -> Exception:
    """A :class:`~telerecon.channel.realtime.LiveError` (exit 2), imported only when one is
    raised: :mod:`telerecon.sinks` imports this module, and stays light."""
    from telerecon.channel.realtime import LiveError

    return LiveError(message)


class Child:
    """One supervised process speaking the control protocol.

    ``terminal``: it keeps this terminal as its stdin and stderr (the keyboard
    operator), and takes GO on a pipe of its own (``--control-fd FD``) instead.
    """

    def __init__(self, name: str, argv: list[str], terminal: bool = False,
                 pass_fds: tuple[int, ...] = ()) -> None:
        self.name = name
        self.ctl = None
        preexec = dies_with_this_process(signal.SIGTERM)
        if terminal:
            r, w = os.pipe()
            try:
                self.proc = subprocess.Popen(
                    [*argv, "--control-fd", str(r)], stdin=None, stdout=subprocess.PIPE,
                    stderr=None, text=True, preexec_fn=preexec,
                    start_new_session=True, pass_fds=(r, *pass_fds))
            except BaseException:
                os.close(w)
                raise
            finally:
                os.close(r)
            self.ctl = os.fdopen(w, "w")
        else:
            self.proc = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, preexec_fn=preexec, start_new_session=True, pass_fds=pass_fds)
        self.stats: dict | None = None

    def ready(self, deadline: float) -> None:
        """Wait (until ``deadline``, ``time.monotonic``) for its READY line."""
        line = _readline(self.proc, deadline)
        if line.strip() != "READY":
            raise _error(f"the {self.name} process did not start: {self.error(line)}")

    def go(self, epoch: float) -> None:
        f = self.ctl or self.proc.stdin
        f.write(f"GO {epoch!r}\n")
        f.flush()

    def error(self, line: str = "") -> str:
        """The last line it wrote on stderr (or ``line``, or its exit status)."""
        with contextlib.suppress(Exception):
            self.proc.wait(2)
        err = (self.proc.stderr.read() if self.proc.stderr is not None
               and self.proc.poll() is not None else "") or line
        lines = [x for x in err.strip().splitlines() if x.strip()]
        return lines[-1][-300:] if lines else f"exit status {self.proc.poll()}"

    def finish(self, timeout: float) -> dict:
        """Wait for it to end (killed after ``timeout`` s); return its statistics."""
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise _error(f"the {self.name} process did not finish in time") from None
        if self.proc.returncode != 0:
            lines = [x for x in (err or "").strip().splitlines() if x.strip()]
            raise _error(f"the {self.name} process failed: "
                         f"{lines[-1][-300:] if lines else self.proc.returncode}")
        lines = [x for x in out.strip().splitlines() if x.startswith("{")]
        if not lines:
            raise _error(f"the {self.name} process printed no statistics")
        self.stats = json.loads(lines[-1])
        return self.stats

    def terminate(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL to its whole process group, and reap it."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def close(self) -> None:
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr, self.ctl):
            with contextlib.suppress(Exception):
                f.close()


def _readline(proc: subprocess.Popen, deadline: float) -> str:
    import select

    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return proc.stdout.readline()
        r, _, _ = select.select([proc.stdout], [], [], 0.1)
        if r:
            return proc.stdout.readline()
    raise _error("a live process did not get ready in time")


class Supervisor:
    """The children of one run; none outlives the ``with`` block.

    On the way out, whatever the way, every child still running gets SIGTERM
    (in the order started); one still running ``grace`` s later gets SIGKILL,
    its whole process group with it; then every pipe is closed.
    """

    def __init__(self, grace: float = 5.0) -> None:
        self.grace = grace
        self.children: list[Child] = []

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self, name: str, argv: list[str], terminal: bool = False,
              pass_fds: tuple[int, ...] = ()) -> Child:
        c = Child(name, argv, terminal, pass_fds)  # a Popen that fails leaves nothing to stop
        self.children.append(c)
        return c

    def ready(self, timeout: float, stop=lambda: False) -> None:
        """Wait for every child's READY, ``timeout`` s for all; ``stop()`` true between two
        of them raises KeyboardInterrupt (a Ctrl-C while they are built)."""
        deadline = time.monotonic() + timeout
        for c in self.children:
            c.ready(deadline)
            if stop():
                raise KeyboardInterrupt

    def go(self, epoch: float) -> None:
        for c in self.children:
            c.go(epoch)

    def stop(self) -> None:
        for c in self.children:
            c.terminate()
        # one grace period for them all (each child's wait takes what is left of it):
        # n children that ignore SIGTERM waited n graces
        end = time.monotonic() + self.grace
        for c in self.children:
            try:
                c.proc.wait(max(end - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                c.kill()
            c.close()


# ---------------------------------------------------------------------- the child's side


class Stop:
    """SIGINT/SIGTERM set a flag the loops check every tick: they end cleanly."""

    def __init__(self) -> None:
        self.got: list[int] = []
        self.old = {}

    def __enter__(self) -> Stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.old[sig] = signal.signal(sig, lambda s, f: self.got.append(s))
        return self

    def __exit__(self, *exc) -> None:
        for sig, h in self.old.items():
            signal.signal(sig, h)

    def __call__(self) -> bool:
        return bool(self.got)


def handshake(control: bool, fd: int | None = None) -> float | None:
    """With ``--control``: say READY, wait for GO (on stdin, or on ``fd``); return the
    epoch (None without ``--control``: start now)."""
    if not control:
        return None
    print("READY", flush=True)
    line = (os.fdopen(fd).readline() if fd is not None else sys.stdin.readline()).split()
    if len(line) != 2 or line[0] != "GO":
        raise _error("--control: expected 'GO <epoch>' on stdin")
    return float(line[1])
