"""The local side: observers that reconstruct the present remote state from what arrived.

``observers`` (the compiled loop of every built-in method), ``cascade``
(chains of those observers, each bridging part of the delay), ``stages``
(each built-in method's keys, their checks, its factory and colour, one module
each), ``registry`` (every method by name, built-in or plug-in) and
``pipeline`` (the local side assembled
from a scenario: the channel's output and every selected observer) and
``online`` (:class:`OnlineLocal`: the observers fed packet by packet, as
``telerecon local`` runs them).  Names load on first use, so reading the
registry costs no compilation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from telerecon._lazy import lazy_names

_NAMES = {
    "Extrapolation": "telerecon.local.baselines",
    "BASELINES": "telerecon.local.registry",
    "BUILT_IN": "telerecon.local.registry",
    "Cascade": "telerecon.local.cascade",
    "HeldCascade": "telerecon.local.cascade",
    "LocalChunk": "telerecon.local.pipeline",
    "LocalPipeline": "telerecon.local.pipeline",
    "Observer": "telerecon.local.observers",
    "OnlineLocal": "telerecon.local.online",
    "ReceiveStats": "telerecon.local.online",
    "ObserverChunk": "telerecon.local.observers",
    "PAPER": "telerecon.local.registry",
    "PredictedCascade": "telerecon.local.cascade",
    "make_observer": "telerecon.local.pipeline",
    "methods": "telerecon.local.registry",
    "register_observer": "telerecon.local.registry",
}
__all__ = ["BASELINES", "BUILT_IN", "Cascade", "Extrapolation", "HeldCascade", "LocalChunk",
           "LocalPipeline", "Observer", "ObserverChunk", "OnlineLocal", "PAPER",
           "PredictedCascade", "ReceiveStats", "make_observer", "methods", "register_observer"]
__getattr__ = lazy_names(__name__, _NAMES)

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.local.cascade import Cascade, HeldCascade, PredictedCascade
    from telerecon.local.observers import Observer, ObserverChunk
    from telerecon.local.online import OnlineLocal, ReceiveStats
    from telerecon.local.pipeline import LocalChunk, LocalPipeline, make_observer
    from telerecon.local.registry import BUILT_IN, PAPER, methods, register_observer
