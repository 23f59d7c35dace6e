"""The local side: observers that reconstruct the present remote state."""

from local.observers import KINDS, Cascade, Observer, ObserverChunk

METHODS = (*KINDS, "cascade")

__all__ = ["METHODS", "Cascade", "Observer", "ObserverChunk"]
