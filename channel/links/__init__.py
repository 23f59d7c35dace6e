"""A link's config table, assembled from every link model's keys (``channel/links/``).

:class:`LinkConfig` is one flat dataclass of every model's ``CONFIG`` in
:data:`~telerecon.channel.links.registry.LINK_MODULES` order; ``[channel]``
(:class:`ChannelConfig`, the measurements' link, remote -> local) and
``[channel.forward]`` (:class:`ForwardConfig`, the commands', local -> remote)
are two of it.  :func:`validate_channel` runs each model's ``validate`` on both.

Light on purpose: :mod:`telerecon.config` imports it, so nothing here imports
numpy or numba at module level (a model's factory imports its stage's code).
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

from telerecon.channel.links.registry import LINK_MODULES, Link, links, make_channel
from telerecon.options import opt

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.channel.packets import LinkModel
    from telerecon.config import Config

__all__ = ["LINK_MODULES", "ChannelConfig", "ForwardConfig", "Link", "LinkConfig", "links",
           "make_channel", "validate_channel"]


class _LinkTable:
    """What a link's table answers beyond its keys (the fields are the models')."""

    #: whether a constant delay is carried by :class:`ConstantDelay`, which shifts whole
    #: samples (the measurements' link); the commands' link holds each tick instead
    whole_steps = False

    @property
    def is_constant(self) -> bool:
        """A constant delay without faults: the exact constant-delay path."""
        return (self.delay_amplitude == 0 and self.jitter == 0 and self.loss == 0
                and self.duplicate == 0 and self.rate == 0)

    def period(self, dt: float) -> int:
        """Steps between packets at step ``dt`` (s); 0 = one per step, no rate given.

        :func:`validate_channel` has checked that ``rate`` is 0 or a whole number of
        steps per packet between 1 and sim.T / sim.dt.
        """
        return 0 if self.rate <= 0 else max(1, round(1.0 / (self.rate * dt)))

    def link_model(self, dt: float) -> LinkModel:
        """This direction as a :class:`telerecon.channel.LinkModel` at step ``dt`` (s)."""
        from telerecon.channel import LinkModel

        return LinkModel(delay=self.delay, amplitude=self.delay_amplitude,
                         frequency=self.delay_frequency, jitter=self.jitter, loss=self.loss,
                         loss_burst=self.loss_burst, reorder=self.reorder,
                         duplicate=self.duplicate, period=self.period(dt))


def _link_config() -> type:
    # every model's keys, flat: the bases' fields are listed from the last base of the
    # MRO to the first, so the models are passed in reverse
    parts = [m.CONFIG for m in map(importlib.import_module, LINK_MODULES)
             if getattr(m, "CONFIG", None) is not None]
    cls = dataclasses.make_dataclass("LinkConfig", [], bases=(_LinkTable, *reversed(parts)))
    cls.__doc__ = "One direction of the link (see channel/packets.py for the packet model)."
    cls.__module__ = __name__  # pickled by this name
    return cls


#: one direction of the link: every link model's keys
LinkConfig = _link_config()


@dataclass
class ForwardConfig(LinkConfig):
    """Local -> remote link of the commands (the reference); no delay, as in the paper."""


@dataclass
class ChannelConfig(LinkConfig):
    """Remote -> local link of the measurements and torque estimates."""

    whole_steps = True  # its constant delay is a ConstantDelay (not a field: no annotation)

    delay: float = opt(2.0, "constant (or mean) delay d0 (s); a multiple of sim.dt on a "
                       "constant link")
    forward: ForwardConfig = opt(ForwardConfig, "the local -> remote link of the commands")


def validate_channel(cfg: Config) -> None:
    """Check both links of ``[channel]`` with every link model's ``validate``."""
    for name, link in (("channel", cfg.channel), ("channel.forward", cfg.channel.forward)):
        for model in links():
            if model.validate is not None:
                model.validate(name, link, cfg.sim)
