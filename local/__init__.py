"""The local side: observers that reconstruct the present remote state."""

from local.observers import KINDS, Observer, ObserverChunk

METHODS = tuple(KINDS)

__all__ = ["METHODS", "Observer", "ObserverChunk"]
