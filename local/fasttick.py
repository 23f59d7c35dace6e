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
"""

from __future__ import annotations

import numpy as np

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
