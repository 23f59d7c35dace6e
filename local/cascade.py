"""The cascade: m observers in a chain, each bridging d/m of the delay.

The paper's remedy for large delays (its reference [39]), which it names but
does not build.  With D = d / dt split into stage delays D_1 .. D_m (the first
D mod m stages bridge one step more)::

    stage 1      driven by the received samples, d old; reconstructs t - (d - D_1 dt)
    stage i > 1  driven by stage i-1's estimate as a sample D_i steps old;
                 reconstructs D_i dt further ahead
    stage m      reconstructs the present

All stages take the same ``valid`` mask, so none runs ahead of the first
arrival.  On a link whose delay varies, stage 1 bridges the age of the
sample in use minus what the later stages bridge.  Two choices of what the
stages take as torque input (``local.cascade_input``), two classes:

:class:`HeldCascade` (``held``, the paper's information)
    every stage is a ``proposed`` or ``hgp`` :class:`~telerecon.local.observers.Observer`
    taking the torque that arrived, k etahat_d (or tauhat_d), held from t - d.
    With m = 1 it is the single-stage observer, bit for bit.

:class:`PredictedCascade` (``predicted``, twin stages)
    every stage is a ``twin`` at its own time: stage i's present lags the real
    one by L_i = D_{i+1} + ... + D_m steps, so it sees the reference L_i late.
    Each models the remote PD on its own estimate plus the one part the link
    tells, the residual of the received sample::

        w = tauhat_d - PD(q_r(t - d), q1d, q2d)                 (PDLaw.residual)

    A twin stage computes its residual from its inputs, tau - PD(its reference
    D_i ago, its input sample); for stage i > 1 the input sample is stage
    i-1's estimate x, so its tau is the torque whose residual is w there::

        tau_i = w + PD(q_r(t - L_{i-1} dt), x1, x2)             (PDLaw.with_residual)

    With m = 1 it is the twin, bit for bit.
"""

from __future__ import annotations

import numpy as np

from telerecon.local.observers import Observer, ObserverChunk
from telerecon.remote.pd import PDLaw
from telerecon.robot.dynamics import Dynamics


class Cascade:
    """What both cascades share: the split of the delay and the chain of stages.

    Parameters
    ----------
    stages : int
        m, the number of stages (at least 1).
    delay_steps : int
        D, the whole delay in steps.
    dt : float
        Step (s).

    Attributes
    ----------
    delays : list of int
        D_i, the steps each stage bridges; they sum to D.
    stages : list of Observer
        The chain, first to last (set by the subclass).
    """

    stages: list[Observer]

    def __init__(self, stages: int, model: Dynamics, delay_steps: int, dt: float) -> None:
        if stages < 1:
            raise ValueError("a cascade needs at least one stage")
        base, extra = divmod(delay_steps, stages)
        self.delays = [base + (1 if i < extra else 0) for i in range(stages)]
        self.model = model
        self.dt = dt

    @property
    def compiled(self) -> bool:
        """Whether every stage runs the compiled loop."""
        return all(s.compiled for s in self.stages)

    @property
    def blown_at(self) -> int | None:
        """The first step at which a stage blew up and was frozen, or None."""
        steps = [s.blown_at for s in self.stages if s.blown_at is not None]
        return min(steps) if steps else None

    def _ages(self, received: dict[str, np.ndarray]) -> tuple[np.ndarray, dict, list]:
        """The sample ages (steps), stage 1's input, and the later stages' ages."""
        n = len(received["valid"])
        rest = sum(self.delays[1:])
        age = received.get("age")
        age = np.full(n, sum(self.delays), np.int64) if age is None else age
        # stage 1 bridges what the later stages do not; they bridge d/m each
        first = {**received, "age": np.maximum(age - rest, 0)}
        later = [np.full(n, Di, np.int64) for Di in self.delays[1:]]
        return age, first, later

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        """Consume received samples (as :meth:`Observer.step`); the last stage's estimate."""
        raise NotImplementedError


class HeldCascade(Cascade):
    """The cascade with the paper's information: every stage takes the torque that arrived.

    Parameters
    ----------
    stages : int
        m.
    stage : {"proposed", "hgp"}
        The structure of each stage.
    model : Dynamics
        Nominal model.
    delay_steps : int
        D, the whole delay in steps.
    dt : float
        Step (s).
    x0, xd0 : array_like
        Initial estimate (rad, rad/s).
    **kwargs
        Passed to each stage's :class:`~telerecon.local.observers.Observer`
        (``Kp``, ``alpha``, ``k``, ...).
    """

    def __init__(self, stages: int, stage: str, model: Dynamics, delay_steps: int, dt: float,
                 x0, xd0, **kwargs) -> None:
        super().__init__(stages, model, delay_steps, dt)
        if stage not in ("proposed", "hgp"):
            raise ValueError(f"a cascade stage is 'proposed' or 'hgp', not {stage!r}")
        self.stages = [Observer(stage, model, Di, dt, x0, xd0, **kwargs) for Di in self.delays]

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        _, first, later = self._ages(received)
        out = self.stages[0].step(first)
        for s, a in zip(self.stages[1:], later, strict=True):
            out = s.step({**received, "q": out.x1, "qd": out.x2, "age": a})
        return out


class PredictedCascade(Cascade):
    """The cascade of twin stages, each modelling the remote PD at its own time.

    Parameters
    ----------
    stages : int
        m.
    model : Dynamics
        Nominal model.
    delay_steps : int
        D, the whole delay in steps.
    dt : float
        Step (s).
    x0, xd0 : array_like
        Initial estimate (rad, rad/s).
    pd : PDLaw
        The remote's PD law.
    reference : Reference
        What the local side commanded, ``reference(t) -> (q_r, qd_r)``.
    Kp : float
        Each twin stage's Kp_twin.
    **kwargs
        Passed to each stage's :class:`~telerecon.local.observers.Observer`
        (``alpha``, ...).

    Attributes
    ----------
    lags : list of int
        L_i, the steps by which stage i's present lags the real one.
    """

    def __init__(self, stages: int, model: Dynamics, delay_steps: int, dt: float, x0, xd0, *,
                 pd: PDLaw, reference, Kp: float = 1.0, **kwargs) -> None:
        super().__init__(stages, model, delay_steps, dt)
        if reference is None:
            raise ValueError("a cascade with predicted input needs the reference and PD gains")
        # stage i's present lags the real one by the delay the later stages bridge
        self.lags = [sum(self.delays[i + 1:]) for i in range(stages)]
        self.pd, self.reference = pd, reference
        self.stages = [Observer("twin", model, Di, dt, x0, xd0, Kp=Kp, pd=pd,
                                reference=reference, reference_lag=lag * dt, **kwargs)
                       for Di, lag in zip(self.delays, self.lags, strict=True)]
        self._k = 0

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        age, first, later = self._ages(received)
        n = len(received["valid"])
        t = (self._k + np.arange(n)) * self.dt
        self._k += n
        # w = tauhat - PD, seen at t - d on the received sample
        qr, qdr = self.reference(np.maximum(t - age * self.dt, 0.0))
        valid = received["valid"][:, None]
        w = np.where(valid, self.pd.residual(received["tau_hat"], qr, received["q"], qdr,
                                             received["qd"]), 0.0)
        out = self.stages[0].step(first)
        for s, lag_prev, a in zip(self.stages[1:], self.lags[:-1], later, strict=True):
            qr_i, qdr_i = self.reference(np.maximum(t - lag_prev * self.dt, 0.0))
            tau = self.pd.with_residual(w, qr_i, out.x1, qdr_i, out.x2)
            out = s.step({**received, "q": out.x1, "qd": out.x2, "tau_hat": tau, "age": a})
        return out
