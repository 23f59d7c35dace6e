"""What the one-tick path of the live local side shares: references evaluated ahead.

A live tick steps every observer one sample.  What made it cost was not the
arithmetic but the numpy set-up around it; the heaviest part was evaluating
the commanded reference at one time (twice per tick for the twin, once more
for the command).  :class:`TickReference` evaluates a *pure* reference (one
whose value at a time depends on that time only: the paper's, sines, a file,
any of them seen through a constant forward delay) for a block of ticks at
once and hands out one row per tick.

The block's times are computed with exactly the operations the batch path
uses for each tick (``max(k dt - A dt - lag, 0)`` element by element), and a
pure reference is elementwise, so a row of the block is the same float as an
evaluation at that tick alone: the one-tick path and the batch path give the
same numbers bit for bit.  A reference that is not pure (the live local's
record of what an operator sent, a plug-in's) is evaluated tick by tick.

The tick's own bookkeeping is compiled too: :func:`tick_prelude` is
``OnlineLocal.step_one``'s choice of the sample (its age, whether it is in
use, the link up or down) and the received block written, and each
``ONE_GROUP`` entry is that prelude, the twin's two reference rows looked up in
blocks and the observers' group (``ObserverGroup``) stepped, in one call:
per tick that was forty-odd lines of Python, a dozen numpy scalar writes and
two compiled calls, about half of the live local's CPU on ``ideal``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from telerecon.jit import njit
from telerecon.local.baselines import _extrapolate
from telerecon.remote.reference import (
    FileReference,
    LaggedReference,
    PaperReference,
    SinesReference,
)

#: references whose value at t depends on t only, evaluated element by element
PURE_TYPES = (PaperReference, SinesReference, FileReference)


def is_pure(ref) -> bool:
    """Whether ``ref(t)`` depends on ``t`` only, element by element (so it may be
    evaluated ahead of time, for a block of ticks)."""
    if isinstance(ref, LaggedReference):
        return is_pure(ref.reference)
    return isinstance(ref, PURE_TYPES)


class TickReference:
    """``ref`` at tick ``k``, seen ``A`` ticks late and ``lag`` seconds late, from blocks.

    :meth:`at` returns ``(q_r, qd_r)``, two (1, n) C-contiguous views, for the
    time ``max(k dt - A dt - lag, 0)`` (``A = None``: ``max(k dt - lag, 0)``;
    ``clip = False``: ``k dt`` as it is).  Each ``A`` keeps its own block of
    ``block`` ticks (the ages of a live link come and go: a few blocks are kept,
    the least recently made dropped).  The views stay valid until the block
    they come from is replaced.
    """

    def __init__(self, ref, dt: float, lag: float = 0.0, block: int = 256,
                 keep: int = 8, clip: bool = True) -> None:
        if not is_pure(ref):
            raise ValueError("TickReference needs a pure reference (see is_pure)")
        self.ref = ref
        self.dt = float(dt)
        self.lag = float(lag)
        self.block = int(block)
        self.keep = int(keep)
        self.clip = clip
        self._blocks: dict = {}  # A -> (k0, q, qd)
        self._prog: np.ndarray | bool | None = None  # program's (None: not yet asked)
        self._row: tuple | None = None  # late's rows

    def _fill(self, k: int, A: int | None):
        t = (k + np.arange(self.block)) * self.dt
        if self.clip:
            # the batch path's operations, in its order (Observer.references)
            t = np.maximum(t - self.lag, 0.0) if A is None else \
                np.maximum(t - A * self.dt - self.lag, 0.0)
        q, qd = self.ref(t)
        # arrays of their own (writable, C-contiguous): what the compiled loops take
        blk = (k, np.array(q, dtype=float, order="C"), np.array(qd, dtype=float, order="C"))
        if A not in self._blocks and len(self._blocks) >= self.keep:
            del self._blocks[next(iter(self._blocks))]
        self._blocks[A] = blk
        return blk

    def at(self, k: int, A: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        blk = self._blocks.get(A)
        if blk is None or not 0 <= k - blk[0] < self.block:
            blk = self._fill(k, A)
        i = k - blk[0]
        return blk[1][i:i + 1], blk[2][i:i + 1]

    def late(self, k: int, A: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`at` ``(k, A)``, evaluated at its one time where the reference is one a
        compiled call evaluates (:func:`ref_program`), into two rows of this object's that
        the next call overwrites.  A live link's age wanders (on ``arm7_hard`` in a slow
        hour 38 ages in 15 s, 2001 +- 15 ticks): a block per age evaluated 256 ticks to
        use one in 38, 268 blocks a second, 14 % of the live local's CPU samples."""
        prog = self.program
        if prog is None:
            return self.at(k, A)
        if self._row is None:
            row = np.empty((2, 1, np.shape(self.ref(np.zeros(1))[0])[1]))
            self._row = row[0], row[1], row[0, 0], row[1, 0]
        q, qd, q0, qd0 = self._row
        late_at(prog, k, A, self.dt, self.lag, q0, qd0)
        return q, qd

    @property
    def program(self) -> np.ndarray | None:
        """:func:`ref_program` of the reference, where a late sample's reference is
        evaluated at its one time (its ``clip``: the observers' own); None where it comes
        from the blocks.  Made once."""
        if self._prog is None:
            prog = ref_program(self.ref) if self.clip else None
            self._prog = False if prog is None else prog
        return None if self._prog is False else self._prog


#: the pure references a compiled call evaluates at one time (:func:`ref_program`)
R_PAPER, R_SINES, R_LAG = 1.0, 2.0, 3.0


def ref_program(ref) -> np.ndarray | None:
    """``ref`` as the numbers :func:`_ref_at` evaluates: each LaggedReference's (R_LAG, lag,
    dt), then (R_PAPER, rate, end, amplitude, omega) or (R_SINES, n, offset, amplitude,
    omega, phase: n each); None for any other (a file's: its interpolation stays numpy's)."""
    out: list[float] = []
    while isinstance(ref, LaggedReference):
        out += [R_LAG, float(ref.lag), float(ref.dt)]
        ref = ref.reference
    if type(ref) is PaperReference:
        out += [R_PAPER, ref.ramp_rate, ref.ramp_end, ref.amplitude_b, ref.omega_b]
    elif type(ref) is SinesReference:
        parts = [np.asarray(v, dtype=float) for v in (ref.offset, ref.amplitude, ref.omega,
                                                      ref.phase)]
        if any(p.ndim != 1 or len(p) != len(parts[0]) for p in parts):
            return None  # (broadcast shapes: numpy's to evaluate)
        out += [R_SINES, len(parts[0])]
        for p in parts:
            out += p.tolist()
    else:
        return None
    return np.array(out, dtype=float)


@njit(cache=True, inline="always")
def _maximum(a, b):  # pragma: no cover - compiled
    """``np.maximum`` of two floats (NaN, and the first of two equal)."""
    return a if a >= b or a != a else b


@njit(cache=True)
def late_at(prog, k, A, dt, lag, q, qd):  # pragma: no cover - compiled
    """The reference of :func:`ref_program` for tick ``k``'s sample, ``A`` ticks old, into
    ``q``, ``qd`` (n,): at the batch path's time, by its operations in its order
    (``Observer.references``: k dt - A dt - lag, then np.maximum with 0)."""
    t = k * dt - A * dt - lag
    _ref_at(prog, _maximum(t, 0.0), q, qd)


@njit(cache=True)
def _ref_at(prog, t, q, qd):  # pragma: no cover - compiled
    """The reference of :func:`ref_program` at time ``t`` into ``q``, ``qd`` (n,): each
    class's ``__call__`` element by element, its operations in its order (the same
    floats: numpy's sin and cos are libm's, as numba's are; tests/test_fast_tick.py)."""
    i = 0
    while prog[i] == R_LAG:
        lag, dt = prog[i + 1], prog[i + 2]
        if dt <= 0:
            t = _maximum(t - lag, 0.0)
        else:
            j = np.floor((t - lag) / dt + 1e-9)
            t = _maximum(j, 0.0) * dt
        i += 3
    if prog[i] == R_PAPER:
        rate, end, amp, om = prog[i + 1], prog[i + 2], prog[i + 3], prog[i + 4]
        if t <= end:
            q[0] = rate * t
            qd[0] = rate
        else:
            q[0] = rate * end
            qd[0] = 0.0
        q[1] = amp * np.sin(om * t)
        qd[1] = amp * om * np.cos(om * t)
    else:
        n = int(prog[i + 1])
        o = i + 2
        for j in range(n):
            a, w = prog[o + n + j], prog[o + 2 * n + j]
            arg = w * t + prog[o + 3 * n + j]
            q[j] = prog[o + j] + a * np.sin(arg)
            qd[j] = a * w * np.cos(arg)


#: the one-tick prelude's state S (int64): OnlineLocal's max_age; its ``_had``, ``_down``
#: and ``stats.max_age_steps`` (kept here, copied back when they change); the group's
#: twin row (-1: none), the first tick of its reference block now, and the age a call
#: that asked for blocks wanted
(S_MAX_AGE, S_HAD, S_DOWN, S_SEEN, S_TWIN, S_KN, S_AGE) = range(7)
S_SIZE = 7
#: a call's outcome, bits: a sample stamped in the future was aged 0 (``stats.future``);
#: a tick down (``down_ticks``); the link went down (``link_downs``); ``_had``, ``_down``
#: or ``max_age_steps`` changed; the twin's reference blocks do not hold this tick (nothing
#: done: Python fills them, :meth:`TickReference.at`, and calls again); a step that left
#: the rest of its tick to Python (``AdaptiveTwin.loop_finish``: adaptive's re-anchoring or
#: new model), the others bits as they are
T_FUTURE, T_DOWN, T_WENT_DOWN, T_CHANGED, T_REF, T_ADAPT = 1, 2, 4, 8, 16, 32
#: a step's ``ext`` where it takes none (:func:`_one_group`'s)
NO_EXT = np.zeros(0)


@njit(cache=True, inline="always")
def _age(t_now, stamp, offset, have, dt, S):  # pragma: no cover - compiled
    """The tick's sample: (age, whether in use, whether stamped in the future), as
    ``step_one`` computes them (``round``: to even, as ``np.rint``)."""
    a = 0
    ok = False
    fut = False
    if have:
        a = np.int64(np.rint((t_now - (stamp - offset)) / dt))
        if a < 0:
            fut = True
            a = 0
        ok = a <= S[S_MAX_AGE]
    if not ok:
        a = 0
    return a, ok, fut


@njit(cache=True, inline="always")
def _take(a, ok, fut, newv, S, block, valid, age):  # pragma: no cover - compiled
    """``step_one``'s effects of the sample chosen: the received block, valid and age, the
    link's state and counts (as T_* bits)."""
    code = T_FUTURE if fut else 0
    if ok:
        for i in range(len(block)):
            block[i] = newv[4 + i]
        if a > S[S_SEEN]:
            S[S_SEEN] = a
            code |= T_CHANGED
        if S[S_HAD] == 0:
            S[S_HAD] = 1
            code |= T_CHANGED
    else:
        block[:] = 0.0
    valid[0] = ok
    age[0] = a
    if S[S_HAD] != 0:
        down = 0 if ok else 1
        if down:
            code |= T_DOWN
            if S[S_DOWN] == 0:
                code |= T_WENT_DOWN
        if down != S[S_DOWN]:
            S[S_DOWN] = down
            code |= T_CHANGED
    return code


@njit(cache=True)
def tick_prelude(t_now, stamp, offset, have, dt, newv, S, block, valid,
                 age):  # pragma: no cover - compiled
    """``OnlineLocal.step_one``'s sample chosen and written (where no group steps)."""
    a, ok, fut = _age(t_now, stamp, offset, have, dt, S)
    return _take(a, ok, fut, newv, S, block, valid, age)


# bound to each group entry in turn (observers.GROUP), as _LOOP is there
_GROUP = None


def _one_group(t_now, stamp, offset, have, newv, S, block, valid, age, rx, kinds, use_tau,
               gains, dt, p, refn, refa, late, tprog, xs, hist, ints, slot, out, scratch,
               orders, bk, bx0, bxd0, bs, bv, bhas, bslot, ext):  # pragma: no cover - compiled
    """:func:`tick_prelude`, then the group (``_GROUP``) one tick on the twin's reference
    rows (``Observer.tick_references``' rows), then the baselines (``orders`` ...
    ``bslot``: a :class:`~telerecon.local.baselines.BaselineGroup`) as their
    ``step_into`` steps them.  ``rx`` is ``block`` as (4, 1, n).

    The twin's rows: where its reference is one this module evaluates (``tprog``: its
    lag, then :func:`ref_program`'s numbers; empty where it is not), each at its one
    time into ``refn`` (2, 1, n) and ``refa`` (1, 2, 1, n), as :meth:`TickReference.late
    <TickReference.late>` evaluates a late one: nothing to refill, no return to Python
    (at 2 kHz a refill's return, 23 a second, took 235 us at the median, mid-tick).
    Otherwise from blocks: ``refn`` (2, B, n: q, qd from tick S_KN) and ``refa`` (L, 2,
    B, n: slot s the same ``late[s, 1]`` ticks late, from tick ``late[s, 0]``; a live
    link's age moves between a few values, and each has its slot), which Python fills
    when asked (T_REF).  ``ext`` (:data:`NO_EXT`) is another step's (a compiled loop
    calls either with the same arguments: ``AdaptiveTwin.loop_step``)."""
    a, ok, fut = _age(t_now, stamp, offset, have, dt, S)
    tw = S[S_TWIN]
    i = j = s = 0
    if tw >= 0 and len(tprog):
        # Observer.references' times, by its operations in its order (late_at's)
        t = ints[tw, 1] * dt
        _ref_at(tprog[1:], _maximum(t - tprog[0], 0.0), refn[0, 0], refn[1, 0])
        _ref_at(tprog[1:], _maximum(t - a * dt - tprog[0], 0.0), refa[0, 0, 0],
                refa[0, 1, 0])
    elif tw >= 0:
        k = ints[tw, 1]  # the twin's step (its status[0])
        i = k - S[S_KN]
        s = -1
        if 0 <= i < refn.shape[1]:
            for c in range(late.shape[0]):
                j = k - late[c, 0]
                if late[c, 1] == a and 0 <= j < refa.shape[2]:
                    s = c
                    break
        if s < 0:
            S[S_AGE] = a
            return T_REF
    code = _take(a, ok, fut, newv, S, block, valid, age)
    w = 1 if tw >= 0 else 0  # no twin: empty rows (the others never read them)
    _GROUP(kinds, valid, age, rx, use_tau, gains, dt, p, refn[0, i:i + w], refn[1, i:i + w],
           refa[s, 0, j:j + w], refa[s, 1, j:j + w], xs, hist, ints, slot, out, scratch)
    for b in range(orders.shape[0]):
        s = bslot[b]
        _extrapolate(orders[b], bk[b], dt, valid, age, rx[0], rx[1], bx0[b], bxd0[b],
                     bs[b, 0:1], bv[b, 0], bs[b, 1:2], bv[b, 1], bhas[b], out[s, 0], out[s, 1])
        bk[b] += 1
    return code


def _digest() -> str:
    """What the entries compile in, as a name's part: numba's cache checks only the time
    stamp of the file that defines a function, and each entry compiles the group and the
    loop (local/observers.py), the baselines' tick (local/baselines.py), the models' code
    (its ``_TAG``) and this file into itself
    (as local/tickloop.py's wait compiles an entry)."""
    from telerecon.local import baselines
    from telerecon.local import observers as obs

    h = hashlib.sha1(usedforsecurity=False)
    for path in (obs.__file__, baselines.__file__, __file__):
        h.update(Path(path).read_bytes())
    return f"{obs._TAG}_{h.hexdigest()[:8]}"


DIGEST = _digest()


def _entries():
    """The group entry (:func:`_one_group`) of each compiled loop's group."""
    from telerecon.local import observers as obs

    out = {}
    for i, (loop, group) in enumerate(obs.GROUP.items()):
        fn = obs._with_globals(_one_group, f"_one_group{i}_{DIGEST}", {"_GROUP": group})
        out[loop] = njit(cache=True, error_model="numpy", nogil=True)(fn)
    return out


#: the one-tick entry of each compiled loop's ObserverGroup (OnlineLocal.step_one)
ONE_GROUP = _entries()
