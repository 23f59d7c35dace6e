"""The constant delay d0 of a link, and the exact link it makes without faults:
:class:`~telerecon.channel.delay.ConstantDelay`, whole samples shifted by d0 / dt."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from telerecon.channel.links.registry import Link
from telerecon.options import ConfigError, opt

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from telerecon.channel.packets import LinkModel
    from telerecon.config import SimConfig


@dataclass
class DelayConfig:
    """``delay``: the constant (or mean) part of a link's delay."""

    delay: float = opt(0.0, "constant (or mean) delay d0 (s); a multiple of sim.dt on a "
                       "constant link")


def validate(name: str, c: Any, s: SimConfig) -> None:
    """``{name}.delay`` is non-negative, shorter than the run, and a whole number of steps
    where a :class:`ConstantDelay` shifts by it (``c.whole_steps``: the measurements' link;
    the commands' holds each tick from its arrival, so any delay works there)."""
    d = c.delay
    if d < 0:
        raise ConfigError(f"{name}.delay must be non-negative, got {d}")
    # The constant-delay channel shifts whole samples and does not interpolate;
    # a packet link delivers at the first step after arrival, so any delay works.
    if c.whole_steps and c.is_constant and abs(d / s.dt - round(d / s.dt)) > 1e-6:
        raise ConfigError(
            f"{name}.delay ({d} s) must be a multiple of sim.dt ({s.dt} s): "
            "the constant-delay channel does not interpolate")
    if d >= s.T:
        raise ConfigError(f"{name}.delay ({d} s) must be shorter than sim.T ({s.T} s)")


def accepts(model: LinkModel) -> bool:
    """A constant delay without faults or a rate: exactly what ConstantDelay does."""
    return model.faultless_constant


def make(model: LinkModel, dt: float, max_age_steps: int, rng: np.random.Generator) -> Any:
    from telerecon.channel.delay import ConstantDelay, delay_steps

    return ConstantDelay(delay_steps(model.delay, dt))


CONFIG = DelayConfig
LINK = Link("delay", make, accepts)
