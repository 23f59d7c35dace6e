"""The local side online: feed it state packets as they arrive, ask it for the present.

:class:`OnlineLocal` is what ``telerecon local`` runs, with no socket and no
clock of its own, so a user can drive the observers from a real robot's
stream in their own loop (docs/API.md)::

    from telerecon import scenario
    from telerecon.local.online import OnlineLocal

    live = OnlineLocal(scenario("ideal").config, epoch=t0)
    while running:
        for datagram, t_rx in my_socket_reader():
            live.feed(datagram, t_rx)            # bytes in the wire format, or a Packet
        est = live.step(t0 + tick * dt)          # the estimate for this tick's time
        show(est.x1["proposed"][0])

At every tick it uses the newest sample that has arrived (by its time stamp,
so a restarted sender whose sequence numbers start again is still newer) and
its actual age, ``round((t_now - t_sample + offset) / dt)`` steps, exactly as
the simulated packet channel hands the observers the newest sample and its
age.  A sample older than ``max_age`` steps is not used: the link is *down*
and the observers run on their models until a fresh one comes.  A datagram
that does not decode is counted in ``stats.malformed`` and dropped; none
reaches an observer.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from telerecon.channel import wire
from telerecon.local import fasttick as ft
from telerecon.local.baselines import BaselineGroup, Extrapolation
from telerecon.local.observers import ObserverChunk
from telerecon.local.pipeline import LocalChunk, LocalPipeline, make_observer, max_age_steps
from telerecon.robot.nominal import build_nominal

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


def live_max_age(cfg: Config) -> int:
    """The oldest sample (steps) a live local uses: ``local.max_age``, else the link's default.

    Unlike the simulated constant link (exactly D), a live sample is a tick
    or two older now and then: what the sockets and the scheduler add.
    """
    dt = cfg.sim.dt
    if cfg.local.max_age > 0:
        return max(1, round(cfg.local.max_age / dt))
    return cfg.channel.link_model(dt).default_max_age(dt)


@dataclass
class ReceiveStats:
    """What the local side received (``metrics.link``'s receiving half, and ``malformed``)."""

    datagrams: int = 0  #: every datagram fed, good or bad
    packets: int = 0  #: state packets accepted (copies included)
    delivered: int = 0  #: distinct samples that arrived
    reordered: int = 0  #: arrived older than the sample already in use, not used
    future: int = 0  #: stamped later than the tick that used them (clock error), aged 0
    max_age_steps: int = 0  #: the oldest sample in use at any tick
    down_ticks: int = 0  #: ticks with no usable sample after the first had arrived
    link_downs: int = 0  #: times the link went down (newest sample older than max_age)
    malformed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(wire.REASONS, 0))

    @property
    def dropped(self) -> int:
        return sum(self.malformed.values())

    def to_dict(self, dt: float) -> dict:
        return {"datagrams": self.datagrams, "packets": self.packets,
                "delivered": self.delivered, "reordered": self.reordered,
                "future": self.future, "max_age_s": round(self.max_age_steps * dt, 9),
                "down_ticks": self.down_ticks, "link_downs": self.link_downs,
                "malformed_dropped": self.dropped,
                "malformed": {k: v for k, v in self.malformed.items() if v}}


class RecordedReference:
    """What the local side actually sent, tick by tick, as a reference ``ref(t)``.

    The twin models the remote following the commands it received; with an
    operator (or any reference the local side changes as it goes) that is the
    record, not a formula.  Times fall on the ticks (t = k dt); a time before
    the first tick holds the first command, one after the last the last.
    Memory: ``keep`` ticks.
    """

    def __init__(self, n: int, dt: float, keep: int) -> None:
        self.dt = dt
        self.q = np.zeros((keep, n))
        self.qd = np.zeros((keep, n))
        self.k = 0  # ticks recorded

    def add(self, q_r: np.ndarray, qd_r: np.ndarray) -> None:
        i = self.k % len(self.q)
        self.q[i], self.qd[i] = q_r, qd_r
        self.k += 1

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.rint(np.asarray(t, dtype=float) / self.dt).astype(np.int64)
        k = np.clip(k, max(0, self.k - len(self.q)), max(self.k - 1, 0)) % len(self.q)
        return self.q[k], self.qd[k]


def warm_up(cfg: Config, exact: bool = False) -> LocalChunk:
    """Every compiled path of a local side's tick run once, on a throwaway
    :class:`OnlineLocal` of ``cfg``: the one-tick path before any sample and on both kinds
    of sample (a decoded datagram's values, read-only; the compiled wait's, writable:
    numba compiles each apart), the group's members' own one-tick calls, and the batch
    path.  Returns the batch chunk."""
    scratch = OnlineLocal(cfg, exact=exact)
    dt, n = cfg.sim.dt, len(cfg.sim.q0)
    scratch.step_one(0.0)
    z = np.zeros(n)
    scratch.feed(wire.state(0, 0, 0.0, 0.0, 0.0, 0.0, -1, np.asarray(cfg.sim.q0, float), z,
                            z, z))
    c = scratch.step(np.array([dt, 2 * dt]))
    scratch.step_one(3 * dt)  # the one-tick path's kernels (group entry, packed, baselines)
    scratch._new_values = scratch._new_values.copy()
    scratch.step_one(4 * dt)
    if scratch._group is not None:  # and each member's own packed call: a node whose twin
        x1, x2 = np.zeros((1, n)), np.zeros((1, n))  # follows an operator has no group
        for o in scratch._group.observers:
            o.step_into(scratch._rx, x1, x2)
    return c


class OnlineLocal:
    """Every selected observer of a scenario, online.

    Parameters
    ----------
    cfg : Config
        The scenario (its ``local.*``, ``nominal.*``, ``sim.dt``, ``sim.q0``...).
    epoch : float
        The local clock's time of tick 0 (s): the observers' t = 0, when the
        reference started.
    max_age : int, optional
        Oldest usable sample (steps); default :func:`live_max_age`.
    reference : callable, optional
        What the twin takes as commanded (default: the scenario's reference).
    exact : bool
        Lockstep: age samples as the simulated channel does (its ``max_age``
        too), so the numbers equal ``telerecon run`` bit for bit.

    Attributes
    ----------
    offset : float or None
        The remote clock minus this one (s), subtracted from every sample's
        stamp (0 on one host; ``--clock sync`` keeps it estimated).  It is
        applied when a tick is estimated, not when a sample arrives, so a
        refined estimate ages the sample in use correctly.  None: not known
        yet; samples are kept but none is used until it is set.
    stats : ReceiveStats
    """

    def __init__(self, cfg: Config, epoch: float = 0.0, max_age: int | None = None,
                 reference=None, exact: bool = False) -> None:
        self.cfg = cfg
        self.dt = cfg.sim.dt
        self.epoch = float(epoch)
        self.n = len(cfg.sim.q0)
        self.max_age = (max_age_steps(cfg) if exact else live_max_age(cfg)) \
            if max_age is None else int(max_age)
        model = build_nominal(cfg)
        self.methods = list(cfg.local.methods)
        self.observers = {m: make_observer(m, cfg, model.clone(), max_age=self.max_age,
                                           reference=reference) for m in self.methods}
        self._served = self._stand_ins()
        self.offset = 0.0
        self.stats = ReceiveStats()
        self.tick = 0  # the next tick to estimate
        # the newest sample arrived: its (session, seq, t_send) and its payload (a STATE
        # packet's float64 values), kept apart so that a receiver need not build a Packet
        self._new: tuple[int, int, float] | None = None
        self._new_values: np.ndarray | None = None
        # stamps on the sender's clock: ordering them needs no offset, and an offset
        # that changes (clock sync converging) cannot make fresh samples look stale
        self._stamp = -np.inf  # its time stamp, the sender's clock (s)
        self._stamp_prev_tick = -np.inf  # the newest in use at the last tick (for "reordered")
        self._seen: dict[tuple[int, int], float] = {}  # (session, seq) of recent samples
        self._down = False
        self._had = False
        self._one: LocalChunk | None = None  # the one-tick path's buffers (step_one)

    def _stand_ins(self) -> dict[str, str]:
        """Methods another one computes anyway, and which: ``twin`` beside ``adaptive`` on
        an MJCF arm is adaptive's own nominal twin over again (``AdaptiveTwin.stands_for``),
        which then stands for it (its state, its estimates): one MJCF twin a tick less."""
        tw, ad = self.observers.get("twin"), self.observers.get("adaptive")
        stands = getattr(ad, "stands_for", None)
        if tw is None or stands is None or not stands(tw):
            return {}
        self.observers["twin"] = ad.plain
        return {"twin": "adaptive"}

    def _serving(self, step_into, m: str, rx: dict, out1: np.ndarray, out2: np.ndarray):
        """``step_into`` of a method that stands for ``m`` (:meth:`_stand_ins`), writing
        ``m``'s estimates (this tick's rows, :meth:`_use_block` may move them) too."""
        c = self._one
        return step_into(rx, out1, out2, (c.x1[m], c.x2[m]))

    # ---------------------------------------------------------------- input

    def feed(self, datagram: bytes | wire.Packet, t_arrival: float | None = None) -> bool:
        """Take one datagram (bytes in the wire format, or a decoded STATE Packet).

        Returns whether it was a usable state packet; anything else is counted
        (``stats.malformed``) and dropped.  ``t_arrival`` is unused by the
        estimate (the age comes from the stamp) and kept for the caller's
        latency statistics.
        """
        st = self.stats
        if isinstance(datagram, wire.Packet):
            p = datagram
            if p.kind != wire.STATE or p.n != self.n:
                st.datagrams += 1
                st.malformed["unexpected" if p.kind != wire.STATE else "joints"] += 1
                return False
        else:
            p = wire.decode(bytes(datagram), self.n, (wire.STATE,))
            if isinstance(p, str):
                st.datagrams += 1
                st.malformed[p] += 1
                return False
        return self.accept(p.session, p.seq, p.t_send, p.t_sample, p.values)

    def accept(self, session: int, seq: int, t_send: float, stamp: float,
               values: np.ndarray) -> bool:
        """:meth:`feed` of a STATE packet of this joint count, decoded and checked: its
        header's session, seq and t_send, its ``t_sample`` (``stamp``) and its ``values``
        (the float64 payload, kept: not copied)."""
        st = self.stats
        st.datagrams += 1
        st.packets += 1
        key = (session, seq)
        if key not in self._seen:
            self._seen[key] = stamp
            st.delivered += 1
        if stamp < self._stamp_prev_tick:
            st.reordered += 1  # older than what was in use: never used
            return True
        if stamp > self._stamp:
            self._new, self._new_values, self._stamp = (session, seq, t_send), values, stamp
        return True

    # ---------------------------------------------------------------- output

    def step(self, t_now: float | np.ndarray) -> LocalChunk:
        """Advance the observers to the tick(s) at local time(s) ``t_now`` (s).

        One time is one tick; an array of times is several ticks at once (a
        process that fell behind catches up in one chunk).  Returns the
        :class:`~telerecon.local.pipeline.LocalChunk` of those ticks.
        """
        t = np.atleast_1d(np.asarray(t_now, dtype=float))
        n_t = len(t)
        n = self.n
        if self._new is not None and self.offset is not None:
            v, n = self._new_values, self.n
            q, qd, eta, tau = (v[4 + j * n:4 + (j + 1) * n] for j in range(4))
            age = np.rint((t - (self._stamp - self.offset)) / self.dt).astype(np.int64)
            fut = age < 0
            if fut.any():
                self.stats.future += int(fut.sum())
                age[fut] = 0
            valid = age <= self.max_age
        else:
            q = qd = eta = tau = np.zeros(n)
            age = np.zeros(n_t, np.int64)
            valid = np.zeros(n_t, bool)
        age = np.where(valid, age, 0)

        def rows(a):
            out = np.empty((n_t, n))
            out[:] = a
            out[~valid] = 0.0
            return out

        rx = {"q": rows(q), "qd": rows(qd), "eta_hat": rows(eta), "tau_hat": rows(tau),
              "valid": valid, "age": age}
        if valid.any():
            self.stats.max_age_steps = max(self.stats.max_age_steps, int(age[valid].max()))
            self._had = True
        if self._had:
            down = ~valid
            self.stats.down_ticks += int(down.sum())
            if down[-1] and not self._down:
                self.stats.link_downs += 1
            self._down = bool(down[-1])
        outs = {m: o.step(rx) for m, o in self.observers.items() if m not in self._served}
        for m, by in self._served.items():
            p1, p2 = self.observers[by].plain_out
            outs[m] = ObserverChunk(x1=p1, x2=p2)
        outs = {m: outs[m] for m in self.methods}
        if self._one is not None:  # the one-tick prelude goes on from here
            self._mirror()
        self.tick += n_t
        self._stamp_prev_tick = self._stamp
        self._prune()
        return LocalPipeline.assemble(rx, outs)

    def _one_tick_buffers(self) -> LocalChunk:
        """The buffers :meth:`step_one` reuses: what arrived (one row each, the wire's
        q, qd, eta_hat, tau_hat as views of one block) and every method's estimates."""
        n = self.n
        block = np.zeros(4 * n)
        rx = {"q": block[:n].reshape(1, n), "qd": block[n:2 * n].reshape(1, n),
              "eta_hat": block[2 * n:3 * n].reshape(1, n),
              "tau_hat": block[3 * n:].reshape(1, n),
              "valid": np.zeros(1, np.bool_), "age": np.zeros(1, np.int64),
              "block": block.reshape(4, 1, n)}  # the four as one array
        self._rx_block, self._rx = block, rx
        # every method's estimates in one block, (methods, x1/x2, 1, n): the plain observers
        # of one compiled loop write theirs in one call (ObserverGroup), the others by name
        self._xblock = np.zeros((len(self.methods), 2, 1, n))
        steps = [(m, o) for m, o in self.observers.items() if m not in self._served]
        self._group, self._rest = None, steps
        from telerecon.local.observers import Observer, ObserverGroup

        plain = [m for m, o in steps if type(o) is Observer]
        twins = [m for m in plain if self.observers[m].reference is not None]
        members = [m for m in plain if m not in twins[1:]]  # one twin at most
        group = [self.observers[m] for m in members]
        # (the group's entry ages the sample with the group's dt: this side's).  A group of
        # one too: the entry chooses the sample and steps it in one call (arm7_hard's twin
        # beside adaptive, before adaptive stood for it: the tick's hot p50 104-128 -> 65-112
        # us, benchmarks/local_tick.py)
        if group and ObserverGroup.fits(group) and group[0].dt == self.dt:
            self._group = ObserverGroup(group, [self.methods.index(m) for m in members])
            self._rest = [(m, o) for m, o in steps if m not in members]
        self._fast = {m: getattr(o, "step_into", None) for m, o in self.observers.items()}
        for m, by in self._served.items():  # the one standing for it writes its estimates
            self._fast[by] = functools.partial(self._serving, self._fast[by], m)
        self._prelude_buffers()
        xb = self._xblock
        return LocalChunk(valid=rx["valid"], q_d=rx["q"], qd_d=rx["qd"], eta_d=rx["eta_hat"],
                          age=rx["age"], x1={m: xb[i, 0] for i, m in enumerate(self.methods)},
                          x2={m: xb[i, 1] for i, m in enumerate(self.methods)})

    def _prelude_buffers(self) -> None:
        """The compiled prelude's state (local/fasttick.py) and, where the group's loop
        has one, its entry that steps the group in the same call."""
        n = self.n
        self._S = np.zeros(ft.S_SIZE, np.int64)
        self._S[ft.S_MAX_AGE] = self.max_age
        self._mirror()
        self._valid, self._age = self._rx["valid"], self._rx["age"]
        g, self._entry = self._group, None
        self._refn = np.zeros((2, 0, n))  # no blocks yet: the first call asks
        # the twin's late blocks, one slot per age (``late``: its first tick and age; -1 none)
        self._refa = np.zeros((1, 2, 0, n))
        self._late = np.full((1, 2), -1, np.int64)
        self._tprog = np.zeros(0)  # the twin's reference evaluated in the call (none)
        self._S[ft.S_TWIN] = -1
        base = []
        if g is not None:
            self._entry = ft.ONE_GROUP[g.kernel]
            if g.twin is not None:  # (ObserverGroup.fits: its reference is pure)
                self._S[ft.S_TWIN] = g.observers.index(g.twin)
                ref = g.twin._tick_ref
                if ref.program is not None:  # its rows evaluated in the call, in place
                    self._tprog = np.r_[ref.lag, ref.program]
                    self._refn = np.zeros((2, 1, n))
                    self._refa = np.zeros((1, 2, 1, n))
                else:
                    self._refa = np.zeros((ref.keep, 2, ref.block, n))
                    self._late = np.full((ref.keep, 2), -1, np.int64)
                    self._slot = 0  # the slot a new age takes next (round the slots)
            # the baselines stepped in the same call (the rest stay the stages' own)
            base = [m for m, o in self._rest if type(o) is Extrapolation and o.dt == self.dt]
            self._rest = [(m, o) for m, o in self._rest if m not in base]
        self._base = BaselineGroup([self.observers[m] for m in base],
                                   [self.methods.index(m) for m in base], n).arrays

    def _mirror(self) -> None:
        """The link's state as the compiled prelude keeps it, from this object's."""
        S = self._S
        S[ft.S_HAD], S[ft.S_DOWN], S[ft.S_SEEN] = self._had, self._down, self.stats.max_age_steps

    def _refill(self) -> None:
        """The twin's reference blocks for its step now (the prelude asked: T_REF), as
        its ``tick_references`` reads them: TickReference's blocks, each stacked, the
        late one into the slot of its age (a new age: the next slot round).  One slot
        for the age in use was a return to Python at each change of the age, which on
        a live link flips between two values: 155 a second (``ideal``, d = 2 s)."""
        S, g = self._S, self._group
        ref = g.twin._tick_ref
        k, a = int(g.ints[S[ft.S_TWIN], 1]), int(S[ft.S_AGE])
        if not 0 <= k - S[ft.S_KN] < self._refn.shape[1]:
            ref.at(k)
            k0, q, qd = ref._blocks[None]
            self._refn, S[ft.S_KN] = np.stack((q, qd)), k0
        late = self._late
        j = k - late[:, 0]
        if not np.any((late[:, 1] == a) & (j >= 0) & (j < ref.block)):
            ref.at(k, a)
            k0, q, qd = ref._blocks[a]
            same = np.flatnonzero(late[:, 1] == a)
            if len(same):
                s = int(same[0])
            else:
                s, self._slot = self._slot, (self._slot + 1) % len(late)
            self._refa[s, 0], self._refa[s, 1] = q, qd
            late[s] = k0, a

    def _counted(self, future: int, down_ticks: int, link_downs: int) -> None:
        """What the compiled prelude counted (one tick's T_* bits, or the compiled wait's
        tallies of its ticks) into the stats, and the link's state it keeps, back here."""
        st, S = self.stats, self._S
        st.future += future
        st.down_ticks += down_ticks
        st.link_downs += link_downs
        st.max_age_steps = int(S[ft.S_SEEN])
        self._had, self._down = bool(S[ft.S_HAD]), bool(S[ft.S_DOWN])

    def _use_block(self, block: np.ndarray) -> None:
        """Write the estimates into ``block`` (methods, 2, 1, n) from now on."""
        c = self._one
        self._xblock = block
        for i, m in enumerate(self.methods):
            c.x1[m], c.x2[m] = block[i, 0], block[i, 1]

    def step_one(self, t_now: float, out: dict | np.ndarray | None = None) -> LocalChunk:
        """:meth:`step` for one tick, with nothing allocated: the live local side's tick.

        The same numbers as ``step(t_now)``, bit for bit.  The chunk returned, and
        every array in it, is this object's own and is overwritten by the next call
        (copy what you keep).  ``out``: per method, a pair of C-contiguous (1, n)
        arrays the estimates are copied into too; or one C-contiguous float64 block
        (methods, 2, 1, n), x1 then x2 of each method in ``methods``' order (the live
        node's estimates row), written in place.
        """
        c = self._one
        if c is None:
            c = self._one = self._one_tick_buffers()
        pairs = None
        if isinstance(out, np.ndarray):
            if out is not self._xblock:
                self._use_block(out)
        elif out is not None:
            pairs = out
        rx = self._rx
        # the sample (its age, in use or not), the received block and the link's state,
        # compiled (local/fasttick.py), with the group stepped in the same call
        have = self._new is not None and self.offset is not None
        off = self.offset if have else 0.0
        newv = self._new_values if have else self._rx_block
        g = self._group
        if g is not None:
            while True:
                code = self._entry(t_now, self._stamp, off, have, newv, self._S,
                                   self._rx_block, self._valid, self._age, rx["block"],
                                   g.kinds, g.use_tau, g.gains, self.dt, g.p, self._refn,
                                   self._refa, self._late, self._tprog, g.xs, g.hist,
                                   g.ints, g.slot, self._xblock, g._scratch, *self._base,
                                   ft.NO_EXT)
                if code != ft.T_REF:
                    break
                self._refill()
        else:
            code = ft.tick_prelude(t_now, self._stamp, off, have, self.dt, newv, self._S,
                                   self._rx_block, self._valid, self._age)
        if code:
            self._counted(int(bool(code & ft.T_FUTURE)), int(bool(code & ft.T_DOWN)),
                          int(bool(code & ft.T_WENT_DOWN)))
        for m, o in self._rest:
            fast = self._fast[m]
            if fast is not None:
                r = fast(rx, c.x1[m], c.x2[m])
                if r is not None:  # the parameters in use (an observer that identifies)
                    c.params[m] = r
            else:  # a stage without the one-tick path (a plug-in's, adaptive): its own arrays
                r = o.step({k: v.copy() for k, v in rx.items() if k != "block"})
                c.x1[m][:] = r.x1
                c.x2[m][:] = r.x2
                if getattr(r, "params", None) is not None:
                    c.params[m] = r.params
        if pairs is not None:  # the caller's arrays
            for m, (a, b) in pairs.items():
                a[:] = c.x1[m]
                b[:] = c.x2[m]
        self.tick += 1
        self._stamp_prev_tick = self._stamp
        self._prune()
        return c

    @property
    def link_down(self) -> bool:
        """No usable sample at the last tick, though one had arrived before."""
        return self._down

    @property
    def newest(self) -> wire.Packet | None:
        """The newest sample that has arrived (by its stamp), or None (the console reads
        its session and sequence)."""
        if self._new is None:
            return None
        return wire.Packet(wire.STATE, self.n, *self._new, self._new_values)

    def _prune(self) -> None:
        # duplicates are recognised within max_age (plus a margin): memory stays bounded
        if len(self._seen) > 2 * self.max_age + 1024:
            horizon = self._stamp - (self.max_age + 512) * self.dt
            self._seen = {k: s for k, s in self._seen.items() if s >= horizon}
