"""A seeded packet link: time-varying delay, jitter, loss, reordering, duplicates.

The remote side sends a packet every ``period`` steps (``channel.rate``
packets per second; every step by default), stamped with its send step and
carrying that step's sample (q, qd, etahat, tauhat).  For each packet the link
draws, in send order from its own seeded stream:

* its delay: ``d(t_s) = d0 + a sin(omega t_s)`` (the paper's Remark 3; keep
  ``a omega < 1`` so the delay's rate stays below one) plus a jitter that is
  never negative (exponential, mean ``channel.jitter``);
* whether it is lost: Bernoulli with probability ``loss`` when
  ``loss_burst = 1``, else a Gilbert-Elliott chain whose bad state has mean
  length ``loss_burst`` packets and whose long-run loss rate is ``loss``;
* whether it is duplicated (``channel.duplicate``), the copy with a delay of
  its own.

A packet arrives at the first step at or after its arrival time.  With
``reorder = false`` the link is FIFO: a packet is held behind an earlier-sent
slower one.  At every step the local side uses the newest sample, by send
stamp, of all that have arrived, with its age; a late packet older than the
one in use is counted as reordered and ignored.  Samples older than
``max_age`` steps are not used.  Nothing is used before it arrives.

With a constant delay that is a multiple of the step and no faults, the
output equals :class:`~channel.delay.ConstantDelay`'s bit for bit.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from telerecon.channel.delay import ConstantDelay


def _gilbert_elliott(u, p_gb, p_bg, state):
    """Lost flags for uniforms ``u``; ``state[0]`` is 1 in the bad state, carried over
    (compiled on first use, :func:`_ge_kernel`)."""
    return _ge_kernel()(u, p_gb, p_bg, state)


@functools.cache
def _ge_kernel():
    """:func:`_ge_loop` compiled: numba is loaded only by a link with loss bursts (a
    lockstep link, whose fates need nothing else compiled, starts 0.4 s sooner)."""
    from telerecon.jit import njit

    return njit(cache=True)(_ge_loop)


def _ge_loop(u, p_gb, p_bg, state):  # pragma: no cover - compiled
    lost = np.empty(u.shape[0], dtype=np.bool_)
    s = state[0]
    for i in range(u.shape[0]):
        if s == 0:
            if u[i] < p_gb:
                s = 1
        elif u[i] < p_bg:
            s = 0
        lost[i] = s == 1
    state[0] = s
    return lost


#: packets whose fates :meth:`LinkFates.delays_one` draws at once
BLOCK = 1024


@dataclass
class LinkModel:
    """How the link treats packets (see the module docstring)."""

    delay: float = 0.0  #: constant or mean part d0 (s)
    amplitude: float = 0.0  #: a (s)
    frequency: float = 0.0  #: omega (rad/s)
    jitter: float = 0.0  #: mean of the exponential jitter (s)
    loss: float = 0.0  #: long-run loss probability
    loss_burst: float = 1.0  #: mean burst length in packets (1 = Bernoulli)
    reorder: bool = True  #: may a packet overtake an earlier-sent one?
    duplicate: float = 0.0  #: probability that a packet is sent twice
    #: steps between packets; 0 = one per step with no rate given (the exact constant link)
    period: int = 0

    @property
    def faultless_constant(self) -> bool:
        """A constant delay, no faults, no rate: what :class:`ConstantDelay` implements."""
        return (self.amplitude == 0 and self.jitter == 0 and self.loss == 0
                and self.duplicate == 0 and self.period == 0)

    def default_max_age(self, dt: float) -> int:
        """Oldest usable sample (steps) when none is set: twice the worst nominal delay + 1 s."""
        worst = self.delay + abs(self.amplitude) + 5 * self.jitter
        return int(math.ceil((2 * worst + 1.0) / dt))


@dataclass
class LinkStats:
    """What the link did, for ``metrics.link``."""

    sent: int = 0
    delivered: int = 0  #: distinct packets that arrived within the run
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0  #: arrived after a later-sent packet and were not used
    max_age_steps: int = 0  #: the oldest sample in use at any step, once one had arrived

    def to_dict(self, dt: float) -> dict:
        # sent = delivered + lost + still in flight when the run ended
        return {"sent": self.sent, "delivered": self.delivered, "lost": self.lost,
                "in_flight": self.sent - self.delivered - self.lost,
                "duplicated": self.duplicated, "reordered": self.reordered,
                "max_age_s": round(self.max_age_steps * dt, 9)}


class LinkFates:
    """What the link does to each packet, drawn packet by packet from its own stream.

    One implementation for the simulated channel (:meth:`arrivals`, in whole
    steps) and the live relay (:meth:`delays`, in seconds, and
    :meth:`arrivals` in lockstep), so both draw the same fates from the same
    seed.  ``stats`` counts sent, lost and duplicated packets.
    """

    def __init__(self, model: LinkModel, dt: float, rng: np.random.Generator) -> None:
        self.m = model
        self.dt = dt
        self.rng = rng
        self.stats = LinkStats()
        self._ge = np.zeros(1, np.int64)
        self._last_arrival = -1  # FIFO: no packet arrives before this step
        # delays_one: the fates drawn ahead, and whether the delay varies in time
        self._fates: list[tuple[float, ...]] = []
        self._pos = 0
        self._varies = model.amplitude != 0

    def delays(self, sends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(send step, delay in s) of every copy that survives, for packets sent at ``sends``.

        Lost packets are left out; a duplicated one appears twice, its copy
        after all the originals.  FIFO is not applied here (see :meth:`arrivals`).
        """
        m = self.m
        k = len(sends)
        # four uniforms per packet, packet by packet: the stream does not depend on chunking
        u = self.rng.random((k, 4))
        if m.loss <= 0:
            lost = np.zeros(k, bool)
        elif m.loss_burst <= 1:
            lost = u[:, 0] < m.loss
        else:
            p_bg = 1.0 / m.loss_burst
            p_gb = min(1.0, m.loss * p_bg / (1.0 - m.loss)) if m.loss < 1 else 1.0
            lost = _gilbert_elliott(u[:, 0].copy(), p_gb, p_bg, self._ge)
        t = sends * self.dt
        base = m.delay + m.amplitude * np.sin(m.frequency * t)
        jit = -m.jitter * np.log1p(-u[:, 1]) if m.jitter > 0 else 0.0
        # never before it was sent, even where a sinusoid dips below zero
        delay = np.maximum(base + jit, 0.0)
        dup = u[:, 2] < m.duplicate
        jit2 = -m.jitter * np.log1p(-u[:, 3]) if m.jitter > 0 else 0.0
        delay2 = np.maximum(base + jit2, 0.0)
        keep = ~lost
        self.stats.sent += k
        self.stats.lost += int(lost.sum())
        self.stats.duplicated += int((dup & keep).sum())
        delay = np.broadcast_to(delay, (k,))
        delay2 = np.broadcast_to(delay2, (k,))
        return (np.concatenate([sends[keep], sends[keep & dup]]).astype(np.int64),
                np.concatenate([delay[keep], delay2[keep & dup]]))

    def delays_one(self, seq: int) -> tuple[float, ...]:
        """:meth:`delays` of one packet: the delay (s) of each copy, () if it is lost (the
        live relay's per-packet path).

        Its fates are drawn :data:`BLOCK` packets at a time from the same stream in
        the same order, by :meth:`delays`'s own arithmetic (loss, jitter and
        duplicates; the whole delay where it does not vary), so per packet this is a
        list lookup.  A delay that varies in time is the one thing left per packet,
        in scalar code: it may differ from the vectorised one in its last bit
        (``math.sin``), which a real-time relay cannot resolve.  Do not mix it with
        :meth:`delays` on one instance.
        """
        st = self.stats
        st.sent += 1
        i = self._pos
        if i >= len(self._fates):
            self._draw_block()
            i = 0
        self._pos = i + 1
        f = self._fates[i]
        if len(f) != 1:
            if not f:
                st.lost += 1
                return f
            st.duplicated += 1
        if self._varies:  # f holds the jitters: the delay needs the packet's send time
            m = self.m
            base = m.delay + m.amplitude * math.sin(m.frequency * (seq * self.dt))
            return tuple([max(base + j, 0.0) for j in f])
        return f

    def _draw_block(self) -> None:
        """The next :data:`BLOCK` packets' fates for :meth:`delays_one`: per packet () if
        lost, else a delay per copy (with a time-varying delay, a jitter per copy)."""
        lost, dup, jit, jit2 = self.draw_arrays()
        a, b = jit.tolist(), jit2.tolist()
        self._fates = [() if lo else ((x, y) if du else (x,))
                       for lo, du, x, y in zip(lost.tolist(), dup.tolist(), a, b, strict=True)]

    def draw_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The next :data:`BLOCK` packets' fates as arrays: lost, duplicated, and the
        delay of the first copy and of the second (with a time-varying delay, their
        jitters); what :meth:`delays_one` takes them from (the live relay's compiled loop
        takes them as they are; count its packets into :attr:`stats` as it does)."""
        m = self.m
        k = BLOCK
        u = self.rng.random((k, 4))
        if m.loss <= 0:
            lost = np.zeros(k, bool)
        elif m.loss_burst <= 1:
            lost = u[:, 0] < m.loss
        else:
            p_bg = 1.0 / m.loss_burst
            p_gb = min(1.0, m.loss * p_bg / (1.0 - m.loss)) if m.loss < 1 else 1.0
            lost = _gilbert_elliott(u[:, 0].copy(), p_gb, p_bg, self._ge)
        jit = -m.jitter * np.log1p(-u[:, 1]) if m.jitter > 0 else np.zeros(k)
        jit2 = -m.jitter * np.log1p(-u[:, 3]) if m.jitter > 0 else np.zeros(k)
        dup = u[:, 2] < m.duplicate
        if not self._varies:  # delays's arithmetic with its constant base
            jit = np.maximum(m.delay + jit, 0.0)
            jit2 = np.maximum(m.delay + jit2, 0.0)
        return lost, dup, jit, jit2

    def arrivals(self, sends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(send step, arrival step) of every surviving copy: the first step at or after arrival.

        With ``reorder = false`` the link is FIFO: no packet arrives before
        one sent earlier.
        """
        s_out, delay = self.delays(sends)
        a_out = s_out + np.ceil(delay / self.dt - 1e-9).astype(np.int64)
        if not self.m.reorder:
            # FIFO, in send order: a packet never arrives before one sent earlier
            order = np.argsort(s_out, kind="stable")
            a_sorted = np.maximum.accumulate(np.maximum(a_out[order], self._last_arrival))
            if len(a_sorted):
                self._last_arrival = int(a_sorted[-1])
            a_out = np.empty_like(a_sorted)
            a_out[order] = a_sorted
        return s_out, a_out


@dataclass
class _Pending:
    arrival: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    send: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


class PacketChannel:
    """The packet link as a stage: consumes remote samples, produces what has arrived.

    Parameters
    ----------
    model : LinkModel
    dt : float
        Step (s).
    max_age_steps : int
        Samples older than this are not used.
    rng : numpy.random.Generator
        The link's own stream (injected, never global).
    """

    def __init__(self, model: LinkModel, dt: float, max_age_steps: int,
                 rng: np.random.Generator) -> None:
        self.m = model
        self.dt = dt
        self.max_age = int(max_age_steps)
        self.rng = rng
        self.fates = LinkFates(model, dt, rng)
        self.stats = self.fates.stats
        self._pending = _Pending()
        self._newest = -1  # send step of the newest sample delivered so far
        self._arrived_ids: set[int] = set()
        self._k = 0  # first step of the next chunk
        # samples by send step: _buf[key][_lo:_hi] holds the steps from _store_base on, in
        # a buffer that grows by doubling (a chunk is appended in place: concatenating the
        # max_age samples kept for every chunk cost as much as the rest of a one-step chunk)
        self._buf: dict[str, np.ndarray] | None = None
        self._lo = self._hi = 0
        self._store_base = 0
        self.arrivals: list[tuple[int, int]] = []  # (send, arrival) of every delivered copy
        self._record = False

    def link_stats(self, dt: float) -> dict:
        """``metrics.link``: what the link did so far."""
        return self.stats.to_dict(dt)

    def record(self) -> PacketChannel:
        """Keep every (send, arrival) pair in ``arrivals`` (for tests)."""
        self._record = True
        return self

    def _draw(self, sends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arrival steps of the packets sent at ``sends`` (lost ones left out), with copies."""
        return self.fates.arrivals(sends)

    def step(self, samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Send a chunk of samples; return what the local side has at each of those steps.

        The result has the keys of ``samples`` (the newest arrived sample, zero
        before any), ``valid`` and ``age`` (steps), as ConstantDelay's does.
        """
        n = len(next(iter(samples.values())))
        k0 = self._k
        steps = k0 + np.arange(n)
        # keep the samples a packet may still need: the last max_age steps and this chunk
        if self._buf is None:
            self._buf = {key: np.zeros((0, *v.shape[1:])) for key, v in samples.items()}
            self._store_base = k0
        keep_from = max(self._store_base, k0 - self.max_age - 1)
        self._lo += keep_from - self._store_base
        self._store_base = keep_from
        self._append(samples, n)

        sends = steps[(steps % max(self.m.period, 1)) == 0]
        s_new, a_new = self._draw(sends)
        pend = _Pending(np.concatenate([self._pending.arrival, a_new]),
                        np.concatenate([self._pending.send, s_new]))
        now = pend.arrival <= k0 + n - 1
        arr, snd = pend.arrival[now], pend.send[now]
        self._pending = _Pending(pend.arrival[~now], pend.send[~now])
        if self._record:
            self.arrivals += list(zip(snd.tolist(), arr.tolist(), strict=True))
        for s in np.unique(snd).tolist():
            if s not in self._arrived_ids:
                self._arrived_ids.add(s)
                self.stats.delivered += 1

        # newest send stamp arrived by each step (arrivals processed in arrival order)
        best = np.full(n, -1, np.int64)
        if len(arr):
            np.maximum.at(best, arr - k0, snd)
        newest = np.maximum.accumulate(np.maximum(best, self._newest))
        # a packet that arrives after a later-sent one is in use is reordered
        if len(arr):
            order = np.lexsort((snd, arr))
            arr_o, snd_o = arr[order], snd[order]
            before = np.concatenate([[self._newest], newest])[arr_o - k0]  # in use before it
            # among packets arriving at the same step, an earlier-sent one is also late
            same = np.maximum.accumulate(snd_o)
            prev_same = np.concatenate([[-1], same[:-1]])
            prev_same[np.concatenate([[True], arr_o[1:] != arr_o[:-1]])] = -1
            self.stats.reordered += int(((snd_o < before) | (snd_o < prev_same)).sum())
        self._newest = int(newest[-1])
        age = steps - newest
        valid = (newest >= 0) & (age <= self.max_age)
        out = {}
        idx = np.where(valid, newest - self._store_base + self._lo, self._lo)
        for key in samples:
            o = (self._buf[key][idx] if self._hi > self._lo
                 else np.zeros((n, *samples[key].shape[1:])))
            o[~valid] = 0.0
            out[key] = o
        out["valid"] = valid
        out["age"] = np.where(valid, age, 0).astype(np.int64)
        if valid.any():
            self.stats.max_age_steps = max(self.stats.max_age_steps, int(age[valid].max()))
        self._k += n
        return out

    def _append(self, samples: dict[str, np.ndarray], n: int) -> None:
        """This chunk's samples after the kept ones (``_buf[key][_lo:_hi]``), moving the kept
        ones to the front, into a buffer twice as large where they would not fit."""
        lo, hi = self._lo, self._hi
        buf = self._buf
        cap = len(next(iter(buf.values())))
        if hi + n > cap:
            size = hi - lo + n
            grown = {key: (np.zeros((2 * size, *v.shape[1:])) if size > cap else v)
                     for key, v in buf.items()}
            for key, v in buf.items():
                grown[key][:hi - lo] = v[lo:hi]
            buf, lo, hi = grown, 0, hi - lo
        for key, v in samples.items():
            buf[key][hi:hi + n] = v
        self._buf, self._lo, self._hi = buf, lo, hi + n


#: a link as a stage: ``step(samples) -> received`` and ``link_stats(dt)``; the exact
#: constant delay or this (channel/links/ chooses)
Channel = ConstantDelay | PacketChannel
