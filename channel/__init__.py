"""What travels between the remote and the local side."""

from channel.delay import ConstantDelay, delay_steps

__all__ = ["ConstantDelay", "delay_steps"]
