"""What travels between the remote and the local side."""

from channel.delay import ConstantDelay, delay_steps
from channel.packets import LinkModel, LinkStats, PacketChannel, link_model

__all__ = ["ConstantDelay", "LinkModel", "LinkStats", "PacketChannel", "delay_steps",
           "link_model"]
