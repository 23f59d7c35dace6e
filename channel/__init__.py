"""What travels between the remote and the local side.

A link is described by a :class:`LinkModel` (delay, jitter, loss, ...);
:func:`make_channel` builds the stage that carries samples over it, with the
first link model of ``channel/links/`` that accepts it.  Names load on first
use, so reading a link's config (``channel.links``) costs no compilation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from telerecon._lazy import lazy_names

_NAMES = {
    "Channel": "telerecon.channel.packets",
    "ClockSync": "telerecon.channel.clocksync",
    "ConstantDelay": "telerecon.channel.delay",
    "LinkModel": "telerecon.channel.packets",
    "LinkStats": "telerecon.channel.packets",
    "PacketChannel": "telerecon.channel.packets",
    "delay_steps": "telerecon.channel.delay",
    "make_channel": "telerecon.channel.links.registry",
    "offsets": "telerecon.channel.clocksync",
}
__all__ = ["Channel", "ClockSync", "ConstantDelay", "LinkModel", "LinkStats", "PacketChannel",
           "delay_steps", "make_channel", "offsets"]
__getattr__ = lazy_names(__name__, _NAMES)

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.channel.clocksync import ClockSync, offsets
    from telerecon.channel.delay import ConstantDelay, delay_steps
    from telerecon.channel.links.registry import make_channel
    from telerecon.channel.packets import Channel, LinkModel, LinkStats, PacketChannel
