"""The naive baselines any observer must beat: ``hold`` the received sample, or
``extrapolate`` it at constant velocity, or ``extrapolate2`` at constant acceleration,
over its age (local/baselines.py).  They have no keys."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from telerecon.local.registry import Build, Stage

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.local.baselines import Extrapolation


def extrapolation(method: str) -> Callable[[Build], Extrapolation]:
    """The factory of the baseline ``method`` (its order: local.baselines.ORDERS)."""

    def make(b: Build) -> Extrapolation:
        from telerecon.local.baselines import ORDERS, Extrapolation

        s = b.cfg.sim
        return Extrapolation(ORDERS[method], s.dt, s.q0, s.qd0)

    return make


# Okabe-Ito's eighth, black, is the true arm's (palette.TRUE_COLOR, and the report's true
# lines), so hold and extrapolate2 take the colours farthest (CIELAB, in normal vision
# and simulated protan/deutan/tritan vision) from every other colour of the plots
STAGES = (Stage("hold", extrapolation("hold"), color=(119, 34, 0)),  # dark brown
          Stage("extrapolate", extrapolation("extrapolate"), color=(240, 228, 66)),  # yellow
          Stage("extrapolate2", extrapolation("extrapolate2"), color=(136, 0, 238)))  # violet
