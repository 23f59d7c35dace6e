"""The remote side assembled: plant and SMDO as one stage, built from a scenario.

:class:`RemotePipeline` depends on nothing local, so the engine computes its
trajectory once per remote config and reuses it for every case that differs
only in the channel or the local side.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from telerecon.channel import PacketChannel
from telerecon.remote.plant import Plant
from telerecon.remote.reference import (
    FileReference,
    LaggedReference,
    PaperReference,
    SinesReference,
    load_reference_file,
)
from telerecon.remote.smdo import SMDO
from telerecon.robot.nominal import build_nominal

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


@dataclass
class RemoteChunk:
    """What the remote side produced over a chunk (all (N,) or (N, n))."""

    t: np.ndarray  #: sample times (s)
    q: np.ndarray  #: joint angles (rad)
    qd: np.ndarray  #: joint velocities (rad/s)
    tau: np.ndarray  #: torque held over each step, PD + disturbance (N m)
    q_ref: np.ndarray  #: the reference the PD followed (rad)
    w: np.ndarray  #: the disturbance part of tau (N m)
    eta_hat: np.ndarray  #: the SMDO's etahat
    tau_hat: np.ndarray  #: the SMDO's torque estimate (N m)
    qd_hat: np.ndarray  #: the SMDO's velocity estimate (rad/s)

    @staticmethod
    def concat(chunks: list[RemoteChunk]) -> RemoteChunk:
        if len(chunks) == 1:
            return chunks[0]
        return RemoteChunk(**{f.name: np.concatenate([getattr(c, f.name) for c in chunks])
                              for f in dataclasses.fields(RemoteChunk)})

    def slice(self, sl: slice) -> RemoteChunk:
        """The samples ``sl`` of this chunk (views, no copy)."""
        return RemoteChunk(**{f.name: getattr(self, f.name)[sl]
                              for f in dataclasses.fields(RemoteChunk)})


def sent_reference(cfg: Config) -> PaperReference | SinesReference | FileReference:
    """The reference the local side commands.

    ``kind = "file"`` reads ``reference.file`` once per path, modification time
    and size (:func:`~telerecon.remote.reference.load_reference_file`).
    """
    r = cfg.reference
    if r.kind == "sines":
        return SinesReference(tuple(r.offset), tuple(r.amplitude), tuple(r.omega),
                              tuple(r.phase))
    if r.kind == "file":
        return load_reference_file(r.file)
    return PaperReference(r.ramp_rate, r.ramp_end, r.amplitude_b, r.omega_b)


def commanded_reference(cfg: Config):
    """The reference as the remote receives it: delayed by the forward link, if at all."""
    ref = sent_reference(cfg)
    d_f = cfg.channel.forward.delay
    return LaggedReference(ref, d_f) if d_f > 0 else ref


class RemotePipeline:
    """Plant and SMDO: the remote side as one stage.

    ``step(n)`` advances ``n`` steps and returns their :class:`RemoteChunk`.
    Raises ``ValueError`` when the config does not fit the robot.
    """

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        s = cfg.sim
        self.plant = Plant(
            cfg.robot.mjcf, s.dt, s.gravity, s.q0, s.qd0, cfg.controller.kp, cfg.controller.kd,
            commanded_reference(cfg), cfg.disturbance.amplitude, np.random.default_rng(s.seed))
        m = cfg.smdo
        self.smdo = SMDO(build_nominal(cfg), [m.lambda1, m.lambda2, m.lambda3, m.lambda4,
                                              m.lambda5], m.k, m.variant, s.dt, s.qd0)
        fwd = cfg.channel.forward
        self.forward = None
        if not fwd.is_constant:
            # commands cross a packet link of their own: the PD follows what has arrived,
            # and holds the first reference until then
            self.sent = sent_reference(cfg)
            model = fwd.link_model(s.dt)
            self.forward = PacketChannel(model, s.dt, model.default_max_age(s.dt) * 10,
                                         np.random.default_rng([s.seed, 0xF0F0]))
            self._k = 0

    def _received_reference(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        t = (self._k + np.arange(n)) * self.cfg.sim.dt
        self._k += n
        q, qd = self.sent(t)
        rx = self.forward.step({"q": q, "qd": qd})
        q0, qd0 = self.sent(np.zeros(1))
        keep = rx["valid"][:, None]
        return np.where(keep, rx["q"], q0), np.where(keep, rx["qd"], qd0)

    def step(self, n: int, reference: tuple[np.ndarray, np.ndarray] | None = None
             ) -> RemoteChunk:
        """Advance ``n`` steps.  ``reference`` (q_r, qd_r), each (n, joints), is what the
        remote received over them (the live remote's commands); by default the
        scenario's reference, across the forward link as configured."""
        if reference is None and self.forward is not None:
            reference = self._received_reference(n)
        p = self.plant.step(n, reference)
        e = self.smdo.step(p.q, p.qd)
        return RemoteChunk(t=p.t, q=p.q, qd=p.qd, tau=p.tau, q_ref=p.q_ref, w=p.w,
                           eta_hat=e.eta_hat, tau_hat=e.tau_hat, qd_hat=e.qd_hat)
