"""The faults of a link, and the stage that carries them:
:class:`~telerecon.channel.packets.PacketChannel` (a time-varying delay, jitter, loss,
bursts, reordering, duplicates, a packet rate; channel/packets.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from telerecon.channel.links.registry import Link
from telerecon.options import ConfigError, opt

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from telerecon.channel.packets import LinkModel
    from telerecon.config import SimConfig


@dataclass
class PacketConfig:
    """What a packet link does to each packet (the defaults: nothing)."""

    delay_amplitude: float = opt(0.0, "a of d(t) = d0 + a sin(omega t) (s); |a| < sim.T")
    delay_frequency: float = opt(0.0, "omega of d(t) (rad/s); a * omega < 1 (Remark 3)")
    jitter: float = opt(0.0, "mean of the exponential extra delay per packet (s); < sim.T")
    loss: float = opt(0.0, "long-run probability that a packet is lost, in [0, 1)")
    loss_burst: float = opt(1.0, "mean burst length of losses (packets); 1 = Bernoulli")
    reorder: bool = opt(True, "may packets overtake each other (false = FIFO)")
    duplicate: float = opt(0.0, "probability that a packet arrives twice, in [0, 1]")
    rate: float = opt(0.0, "packets per second, 1/(n sim.dt) for a whole n, from 1/sim.T "
                      "to 1/sim.dt; 0 = one per step")


def validate(name: str, c: Any, s: SimConfig) -> None:
    """The faults of the link table ``name`` are in range and its rate is a whole
    number of steps per packet."""
    if not 0 <= c.loss < 1:
        raise ConfigError(f"{name}.loss must be in [0, 1), got {c.loss}")
    if c.loss_burst < 1:
        raise ConfigError(f"{name}.loss_burst must be at least 1 packet, got {c.loss_burst}")
    if c.jitter < 0 or c.rate < 0 or c.delay_frequency < 0:
        raise ConfigError(f"{name}.jitter, {name}.rate and {name}.delay_frequency must be "
                          "non-negative")
    if not 0 <= c.duplicate <= 1:
        raise ConfigError(f"{name}.duplicate must be in [0, 1], got {c.duplicate}")
    if abs(c.delay_amplitude) * c.delay_frequency >= 1:
        raise ConfigError(f"{name}.delay_amplitude * {name}.delay_frequency must be below 1 "
                          "(the delay's rate, Remark 3)")
    # the oldest sample the observers keep grows with these: bounded by the run, so is it
    for part, v in (("jitter", c.jitter), ("delay_amplitude", abs(c.delay_amplitude))):
        if v >= s.T:
            raise ConfigError(f"{name}.{part} ({v:g} s) must be shorter than sim.T ({s.T:g} s)")
    if c.rate > 0:
        # the link sends every n-th step: a rate that is not 1/(n dt) would be rounded
        # to one, and one above 1/dt capped at a packet per step, so both are refused
        if c.rate * s.T < 1:
            raise ConfigError(f"{name}.rate ({c.rate:g} /s) sends one packet in the whole run; "
                              f"it must be at least 1/sim.T = {1 / s.T:g} /s (0 = one per "
                              "step)")
        per = 1.0 / (c.rate * s.dt)  # steps between packets
        if per < 1 - 1e-9:
            raise ConfigError(f"{name}.rate ({c.rate:g} /s) is above one packet per step: at "
                              f"most 1/sim.dt = {1 / s.dt:g} /s (0 = one per step)")
        if abs(per - round(per)) > 1e-6 * per:
            lo, hi = math.floor(per), math.ceil(per)
            raise ConfigError(
                f"{name}.rate ({c.rate:g} /s) is one packet every {per:.4g} steps; the link "
                f"sends every n-th step, so it must be 1/(n sim.dt), e.g. "
                f"{1 / (hi * s.dt):.10g} or {1 / (lo * s.dt):.10g} /s")


def accepts(model: LinkModel) -> bool:
    """Any link: the packet model carries every delay and fault."""
    return True


def make(model: LinkModel, dt: float, max_age_steps: int, rng: np.random.Generator) -> Any:
    from telerecon.channel.packets import PacketChannel

    return PacketChannel(model, dt, max_age_steps, rng)


CONFIG = PacketConfig
LINK = Link("packets", make, accepts)
