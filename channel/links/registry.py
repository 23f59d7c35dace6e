"""The link models, as one table of :class:`Link` records: which stage carries a link.

A link model is a module of ``channel/links/`` that declares, beside its code::

    CONFIG = MyLinkConfig          # its keys of a link's table, a dataclass
    def validate(name, link, sim): ...   # ConfigError on a bad value of them
    LINK = Link("my_link", make, accepts)   # make(model, dt, max_age_steps, rng) -> stage

and is named once in :data:`LINK_MODULES`.  A link's table (``[channel]``,
``[channel.forward]``) is assembled from every module's ``CONFIG`` in that order
(:mod:`telerecon.channel.links`); :func:`make_channel` builds a link with the
first model that accepts its :class:`~telerecon.channel.packets.LinkModel`.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from telerecon.channel import Channel
    from telerecon.channel.packets import LinkModel

#: The link model modules, in the order their keys are listed and their ``accepts`` is
#: asked: the exact constant delay first, the packet link (which takes any) last.
LINK_MODULES: tuple[str, ...] = (
    "telerecon.channel.links.delay",  # channel.delay: ConstantDelay (channel/delay.py)
    "telerecon.channel.links.packets",  # channel.jitter, .loss, ...: PacketChannel (packets.py)
)


@dataclass(frozen=True)
class Link:
    """A link model as the registry holds it.

    Parameters
    ----------
    name : str
        Its name (in messages and tests).
    factory : callable
        ``factory(model, dt, max_age_steps, rng) -> stage``: the link's stage, with
        ``step(samples) -> received`` and ``link_stats(dt)``.
    accepts : callable
        ``accepts(model) -> bool``: whether this model carries ``model``.
    config : type or None
        The dataclass of its keys in a link's table.
    validate : callable or None
        ``validate(name, link, sim)`` raises ConfigError on a bad value of its keys
        of the table ``name`` (``channel``, ``channel.forward``).
    """

    name: str
    factory: Callable[..., Any]
    accepts: Callable[[LinkModel], bool]
    config: type | None = None
    validate: Callable[[str, Any, Any], None] | None = None


@functools.cache
def _links() -> tuple[Link, ...]:
    out = []
    for mod in map(importlib.import_module, LINK_MODULES):
        out.append(Link(mod.LINK.name, mod.LINK.factory, mod.LINK.accepts,
                        getattr(mod, "CONFIG", None), getattr(mod, "validate", None)))
    return tuple(out)


def links() -> tuple[Link, ...]:
    """Every link model, in :data:`LINK_MODULES` order."""
    return _links()


def make_channel(model: LinkModel, dt: float, max_age_steps: int,
                 rng: np.random.Generator) -> Channel:
    """The stage for ``model``: the first link model that accepts it (the exact constant
    delay where it has no faults, else packets).

    ``rng`` is the link's own random stream (unused on a faultless link).
    """
    for link in _links():
        if link.accepts(model):
            return link.factory(model, dt, max_age_steps, rng)
    raise ValueError(f"no link model carries {model!r}")  # pragma: no cover - packets takes any
