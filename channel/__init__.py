"""What travels between the remote and the local side.

A link is described by a :class:`LinkModel` (delay, jitter, loss, ...);
:func:`make_channel` builds the stage that carries samples over it.
"""

from __future__ import annotations

import numpy as np

from telerecon.channel.clocksync import ClockSync, offsets
from telerecon.channel.delay import ConstantDelay, delay_steps
from telerecon.channel.packets import LinkModel, LinkStats, PacketChannel

#: a link as a stage: ``step(samples) -> received`` and ``link_stats(dt)``
Channel = ConstantDelay | PacketChannel


def make_channel(model: LinkModel, dt: float, max_age_steps: int,
                 rng: np.random.Generator) -> Channel:
    """The stage for ``model``: the exact constant delay where it has no faults, else packets.

    ``rng`` is the link's own random stream (unused on a faultless link).
    """
    if model.faultless_constant:
        return ConstantDelay(delay_steps(model.delay, dt))
    return PacketChannel(model, dt, max_age_steps, rng)


__all__ = ["Channel", "ClockSync", "ConstantDelay", "LinkModel", "LinkStats", "PacketChannel",
           "delay_steps", "make_channel", "offsets"]
