"""The local side assembled: the link's output and every selected observer, from a scenario.

:class:`LocalPipeline` consumes :class:`~telerecon.remote.pipeline.RemoteChunk`
chunks through the channel and produces :class:`LocalChunk` chunks; it never
sees anything of the remote but what the channel delivers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from telerecon.channel import Channel, make_channel
from telerecon.local.observers import ObserverChunk
from telerecon.local.registry import Build, import_plugins, stage
from telerecon.local.stages.twin import believed_pd as believed_pd
from telerecon.remote.pipeline import RemoteChunk
from telerecon.robot import Dynamics
from telerecon.robot.nominal import build_nominal

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


@dataclass
class LocalChunk:
    """What the local side had and made over a chunk."""

    valid: np.ndarray  #: (N,) a sample had arrived
    q_d: np.ndarray  #: received angles q(t - d) (0 before the first arrival)
    qd_d: np.ndarray  #: received velocities
    eta_d: np.ndarray  #: received etahat(t - d)
    age: np.ndarray  #: (N,) age of the sample in use, in steps (0 where there is none)
    x1: dict[str, np.ndarray]  #: per method, reconstructed angles
    x2: dict[str, np.ndarray]  #: per method, reconstructed velocities
    #: per method that identifies parameters (its chunks have ``params``), the (N, P)
    #: values in use at each step, named by the observer's ``parameter_names``
    params: dict[str, np.ndarray] = field(default_factory=dict)

    def copy(self) -> LocalChunk:
        """A chunk with arrays of its own (the one-tick path's are reused)."""
        return LocalChunk(valid=self.valid.copy(), q_d=self.q_d.copy(), qd_d=self.qd_d.copy(),
                          eta_d=self.eta_d.copy(), age=self.age.copy(),
                          x1={m: v.copy() for m, v in self.x1.items()},
                          x2={m: v.copy() for m, v in self.x2.items()},
                          params={m: v.copy() for m, v in self.params.items()})

    def slice(self, sl: slice) -> LocalChunk:
        """The samples ``sl`` of this chunk (views, no copy), as RemoteChunk.slice."""
        return LocalChunk(valid=self.valid[sl], q_d=self.q_d[sl], qd_d=self.qd_d[sl],
                          eta_d=self.eta_d[sl], age=self.age[sl],
                          x1={m: v[sl] for m, v in self.x1.items()},
                          x2={m: v[sl] for m, v in self.x2.items()},
                          params={m: v[sl] for m, v in self.params.items()})

    @staticmethod
    def concat(chunks: list[LocalChunk]) -> LocalChunk:
        if len(chunks) == 1:
            return chunks[0]
        cat = np.concatenate
        methods = chunks[0].x1.keys()
        # a method whose observer failed has no params from then on: NaN rows there
        width = {m: v.shape[1] for c in chunks for m, v in c.params.items()}
        return LocalChunk(valid=cat([c.valid for c in chunks]),
                          q_d=cat([c.q_d for c in chunks]),
                          qd_d=cat([c.qd_d for c in chunks]),
                          eta_d=cat([c.eta_d for c in chunks]),
                          age=cat([c.age for c in chunks]),
                          x1={m: cat([c.x1[m] for c in chunks]) for m in methods},
                          x2={m: cat([c.x2[m] for c in chunks]) for m in methods},
                          params={m: cat([c.params[m] if m in c.params
                                          else np.full((len(c.valid), p), np.nan)
                                          for c in chunks]) for m, p in width.items()})


#: The config tables the local pipeline reads itself, besides each selected stage's
#: (``Stage.reads``, :func:`reads`): the measurements' link and its own timing
#: (``channel``, with the commands' link, whose delay the local side knows), its model of
#: the robot (``nominal``, built from ``robot.mjcf`` unless it names its own) and ``local``.
#: The remote side's declaration is :data:`telerecon.remote.pipeline.READS`.
READS: tuple[str, ...] = ("sim", "channel", "nominal", "robot", "local")


def reads(methods: list[str] | tuple[str, ...]) -> tuple[str, ...] | None:
    """Every config table the local side of ``methods`` reads: :data:`READS` and each
    stage's ``reads``, in that order; None when a plug-in runs (it gets the whole config)."""
    out = list(READS)
    for m in methods:
        s = stage(m)
        if s is None or s.reads is None:
            return None
        out += [t for t in s.reads if t not in out]
    return tuple(out)


def max_age_steps(cfg: Config) -> int:
    """The oldest sample the observers use, in steps.

    At most the run's length: no sample is older, and the observers' and the
    link's buffers of this many rows are allocated when they are built.
    """
    if cfg.channel.is_constant:
        return cfg.delay_steps
    if cfg.local.max_age > 0:
        return min(cfg.steps, round(min(cfg.local.max_age, cfg.sim.T) / cfg.sim.dt))
    return min(cfg.steps, cfg.channel.link_model(cfg.sim.dt).default_max_age(cfg.sim.dt))


def make_observer(method: str, cfg: Config, model: Dynamics, *, max_age: int | None = None,
                  reference=None) -> Any:
    """The local method ``method`` of ``cfg``, on the nominal ``model``: what its
    registered stage's factory builds (:mod:`telerecon.local.registry`).

    ``max_age`` (steps) overrides :func:`max_age_steps` (the live local allows
    for the sockets' own latency); ``reference`` overrides what the twin and
    the predicted cascade take as commanded (the live local's record of what
    its operator actually sent).
    """
    import_plugins(cfg.local.plugins)  # a worker process may not have them yet
    s = stage(method)
    if s is None:
        raise ValueError(f"unknown local method {method!r}")
    return s.factory(Build(cfg, model, max_age, reference))


class LocalPipeline:
    """The channel and every selected observer of ``cfg``.

    Raises ``ValueError`` when the config does not fit the robot.
    """

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        # the link's own stream, independent of the disturbance's
        rng = np.random.default_rng([cfg.sim.seed, 0x11CC])
        self.channel: Channel = make_channel(cfg.channel.link_model(cfg.sim.dt), cfg.sim.dt,
                                             max_age_steps(cfg), rng)
        model = build_nominal(cfg)
        # one model per observer: a MuJoCo model holds an MjData, and observers run in threads
        self.observers = {m: make_observer(m, cfg, model.clone()) for m in cfg.local.methods}

    @property
    def parameter_names(self) -> dict[str, tuple[str, ...]]:
        """Per method whose observer identifies parameters, their names (with units)."""
        return {m: tuple(names) for m, o in self.observers.items()
                if (names := getattr(o, "parameter_names", None)) is not None}

    @property
    def parameter_truth(self) -> dict[str, np.ndarray | None]:
        """Per method of :attr:`parameter_names`, the remote's true values (P,), from the
        observer class's ``true_parameters(cfg)`` (None where it has none, or none for
        this robot, or the remote's robot.mjcf is not at hand: a local side with a
        nominal.mjcf of its own need not have it).  For the logs and the metrics
        only: no observer calls it."""
        out: dict[str, np.ndarray | None] = {}
        for m in self.parameter_names:
            truth = getattr(self.observers[m], "true_parameters", None)
            try:
                out[m] = None if truth is None else np.asarray(truth(self.cfg), dtype=float)
            except (ValueError, OSError):
                out[m] = None
        return out

    def link_stats(self) -> dict[str, Any]:
        """``metrics.link``: what the link did over the run so far."""
        return self.channel.link_stats(self.cfg.sim.dt)

    def receive(self, remote: RemoteChunk) -> dict[str, np.ndarray]:
        """What the channel delivers over this chunk."""
        # what the remote sends is what its sensors measured, not the true state
        return self.channel.step({"q": remote.q_m, "qd": remote.qd_m,
                                  "eta_hat": remote.eta_hat, "tau_hat": remote.tau_hat})

    @staticmethod
    def assemble(rx: dict[str, np.ndarray], outs: dict[str, ObserverChunk]) -> LocalChunk:
        return LocalChunk(valid=rx["valid"], q_d=rx["q"], qd_d=rx["qd"], eta_d=rx["eta_hat"],
                          age=rx["age"], x1={m: o.x1 for m, o in outs.items()},
                          x2={m: o.x2 for m, o in outs.items()},
                          params={m: o.params for m, o in outs.items()
                                  if getattr(o, "params", None) is not None})

    def step(self, remote: RemoteChunk) -> LocalChunk:
        rx = self.receive(remote)
        return self.assemble(rx, {m: o.step(rx) for m, o in self.observers.items()})
