"""An operator in the loop: keys in a terminal nudge the commanded reference.

:class:`KeyboardOperator` reads key presses from a terminal without blocking
and keeps one offset per joint; :class:`OperatorReference` adds those offsets
to a scenario's reference, so the local side commands ``base + offsets``::

    with KeyboardOperator(n_joints=2) as op:      # stdin, in cbreak mode
        print(op.help_text(), file=sys.stderr)
        ref = OperatorReference(sent_reference(cfg), op)
        while not op.quit_requested:
            op.poll()                             # never blocks
            q_r, qd_r = ref(np.array([t]))        # what to send at this tick
            ...

Keys: ``1`` .. ``9`` select that joint, up/down arrow, ``+``/``-`` (also
``=``/``_``) or ``w``/``s`` move the selected joint's target by ``step`` rad,
``0`` or ``r`` put every offset back to zero, ``q`` asks to quit.  Ctrl-C
still interrupts: cbreak mode keeps the terminal's signal keys.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import tty
import weakref
from typing import Any, Protocol

import numpy as np

from telerecon.remote.reference import Reference

#: how many reads one poll makes at most, so a flood of input cannot stall a tick
_MAX_READS = 64

_ESC = 0x1B
#: the final byte of the cursor keys: ESC [ A or ESC O A (application cursor mode)
_ARROWS = {ord("A"): +1, ord("B"): -1}
_UP = frozenset(b"+=w")
_DOWN = frozenset(b"-_s")
_RESET = frozenset(b"0r")


def _restore(fd: int, attrs: list[Any]) -> None:
    """Put the terminal back as it was; a terminal already gone is no error."""
    try:
        # TCSADRAIN, not TCSAFLUSH: keys typed after the last poll go to the shell
        termios.tcsetattr(fd, termios.TCSADRAIN, attrs)
    except (termios.error, OSError):
        pass


class KeyboardOperator:
    """Key presses on a terminal, read without blocking, as per-joint target offsets.

    Parameters
    ----------
    n_joints : int
        Number of joints of the arm (keys ``1`` .. ``min(n_joints, 9)`` select one).
    step : float, optional
        How far one key press moves the selected joint's target (rad), > 0.
    fd : int, optional
        The terminal's file descriptor; by default ``sys.stdin``'s.

    Raises
    ------
    ValueError
        If ``fd`` is not a terminal, or ``n_joints`` or ``step`` is not positive.

    Notes
    -----
    The terminal is put in cbreak mode (keys arrive one by one and are not
    echoed; Ctrl-C still sends SIGINT) until :meth:`close`, which the context
    manager calls on any exit, exceptions included, as does the garbage
    collector or the interpreter's exit for an operator never closed.  The fd
    is not made non-blocking (stdin often shares its open file with stdout,
    which would then fail with EAGAIN); :meth:`poll` reads only what
    ``select`` says is there.  Offsets are kept as whole numbers of steps, so
    pressing up three times gives exactly ``3 * step``, without drift.
    """

    def __init__(self, n_joints: int, step: float = 0.05, fd: int | None = None) -> None:
        if n_joints < 1:
            raise ValueError(f"the keyboard operator needs at least one joint, got {n_joints}")
        if not (step > 0 and np.isfinite(step)):
            raise ValueError(f"the keyboard operator's step must be positive (rad), got {step}")
        name = "stdin" if fd is None else f"file descriptor {fd}"
        if fd is None:
            try:
                fd = sys.stdin.fileno()
            except (AttributeError, OSError, ValueError):  # closed or replaced stdin
                raise ValueError("--operator keyboard needs a terminal; stdin is not one"
                                 ) from None
        if not os.isatty(fd):
            raise ValueError(f"--operator keyboard needs a terminal; {name} is not one")
        try:
            saved = termios.tcgetattr(fd)
        except termios.error:
            raise ValueError(f"--operator keyboard needs a terminal; {name} is not one"
                             ) from None
        self.fd = fd
        self.n_joints = int(n_joints)
        self.step = float(step)
        self._counts = np.zeros(self.n_joints, dtype=np.int64)
        self._selected = 0
        self._pending = b""  # the start of an escape sequence split across reads
        self.quit_requested = False
        self.input_closed = False  # the terminal went away: nothing more will come
        self._keys = 0
        self._ignored = 0
        self._bytes = 0
        self._finalizer = weakref.finalize(self, _restore, fd, saved)
        tty.setcbreak(fd, termios.TCSANOW)

    # ------------------------------------------------------------------ state

    @property
    def offsets(self) -> np.ndarray:
        """Target offset of each joint (rad), shape (n_joints,); a copy."""
        return self._counts * self.step

    @property
    def selected(self) -> int:
        """The joint the nudge keys move, 0-based."""
        return self._selected

    @property
    def keys_read(self) -> int:
        """Keys recognised and acted on so far (an arrow's three bytes are one key)."""
        return self._keys

    @property
    def ignored(self) -> int:
        """Bytes or escape sequences not recognised (or a joint that does not exist)."""
        return self._ignored

    @property
    def bytes_read(self) -> int:
        """Bytes read from the terminal so far."""
        return self._bytes

    def help_text(self) -> str:
        """What the keys do, in two lines, for the operator's terminal."""
        last = min(self.n_joints, 9)
        pick = "1" if last == 1 else f"1-{last}"
        return (f"operator keys: {pick} select a joint; up/down, +/- or w/s move its target "
                f"by {self.step:g} rad;\n"
                "               0 or r puts every target back; q quits")

    def status_text(self) -> str:
        """One line: the selected joint and every offset (rad)."""
        offs = ", ".join(f"{v:+.3f}" for v in self.offsets)
        return f"joint {self._selected + 1} selected; offsets [{offs}] rad"

    # ------------------------------------------------------------------ input

    def poll(self) -> bool:
        """Read every byte available now, without blocking; apply the keys.

        Returns
        -------
        bool
            Whether the offsets, the selection or :attr:`quit_requested` changed.
        """
        if not self._finalizer.alive:
            raise ValueError("poll() on a closed KeyboardOperator")
        before = (self._counts.copy(), self._selected, self.quit_requested)
        for _ in range(_MAX_READS):
            if self.input_closed:
                break
            try:
                ready, _, _ = select.select([self.fd], [], [], 0.0)
                if not ready:
                    break
                data = os.read(self.fd, 1024)
            except OSError:  # EIO: the terminal hung up
                data = b""
            if not data:
                self.input_closed = True
                break
            self._bytes += len(data)
            self.feed(data)
        return (self._selected != before[1] or self.quit_requested != before[2]
                or not np.array_equal(self._counts, before[0]))

    def feed(self, data: bytes) -> None:
        """Apply ``data`` as if typed (what :meth:`poll` does with what it reads)."""
        buf = self._pending + data
        self._pending = b""
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b != _ESC:
                self._key(b)
                i += 1
                continue
            # ESC [ params final, or ESC O final; wait for more if it is cut short
            if i + 1 == n:
                self._pending = buf[i:]
                return
            intro = buf[i + 1]
            if intro == ord("O"):
                if i + 2 == n:
                    self._pending = buf[i:]
                    return
                self._arrow(buf[i + 2])
                i += 3
            elif intro == ord("["):
                j = i + 2
                while j < n and 0x20 <= buf[j] <= 0x3F:  # parameter and intermediate bytes
                    j += 1
                if j == n:
                    self._pending = buf[i:]
                    return
                # a cursor key with modifiers (ESC [ 1 ; 5 A) is not ours: only plain ones
                if j == i + 2:
                    self._arrow(buf[j])
                else:
                    self._unknown()
                i = j + 1
            else:  # a lone ESC, then an ordinary key
                self._unknown()
                i += 1

    def _arrow(self, final: int) -> None:
        if final in _ARROWS:
            self._nudge(_ARROWS[final])
        else:
            self._unknown()

    def _key(self, b: int) -> None:
        if b in _UP:
            self._nudge(+1)
        elif b in _DOWN:
            self._nudge(-1)
        elif b in _RESET:
            self._counts[:] = 0
            self._keys += 1
        elif ord("1") <= b <= ord("9") and b - ord("1") < self.n_joints:
            self._selected = b - ord("1")
            self._keys += 1
        elif b == ord("q"):
            self.quit_requested = True
            self._keys += 1
        else:
            self._unknown()

    def _nudge(self, sign: int) -> None:
        self._counts[self._selected] += sign
        self._keys += 1

    def _unknown(self) -> None:
        self._ignored += 1

    # ------------------------------------------------------------------ the terminal

    def close(self) -> None:
        """Restore the terminal's settings (idempotent)."""
        self._finalizer()

    def __enter__(self) -> KeyboardOperator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _HasOffsets(Protocol):
    @property
    def offsets(self) -> np.ndarray: ...


class OperatorReference:
    """A reference moved by an operator: ``q_r = base + offsets``, ``qd_r`` = the base's.

    Parameters
    ----------
    base : Reference
        The scenario's reference, ``base(t) -> (q_r, qd_r)``, each (N, n) (rad, rad/s).
    operator : KeyboardOperator or any object with ``offsets``
        The offsets (rad), shape (n,), are read at every call: what the
        operator has set by then applies to every time of that call.

    Notes
    -----
    A key press is a step in ``q_r``; ``qd_r`` is left as the base's rather than
    given an impulse, so the PD meets the step through its stiffness alone.
    The offsets are read once per call: evaluate one tick at a time (as the
    live local side does) to have each tick carry the offsets of its moment.
    """

    def __init__(self, base: Reference, operator: _HasOffsets) -> None:
        n = np.asarray(base(np.zeros(1))[0]).shape[1]
        m = np.asarray(operator.offsets).shape
        if m != (n,):
            raise ValueError(f"the operator has offsets of shape {m}; the reference "
                             f"commands {n} joints")
        self.base = base
        self.operator = operator

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_r + offsets, qd_r)`` at times ``t`` (s, shape (N,)), each (N, n)."""
        q, qd = self.base(t)
        return q + np.asarray(self.operator.offsets, dtype=float), qd
