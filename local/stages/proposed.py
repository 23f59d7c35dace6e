"""``proposed`` (the paper's eq. 16) and ``no_torque`` (the same without the torque
estimate): the compiled loop of local/observers.py with the gains Kp and alpha."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from telerecon.local.registry import Build, Stage
from telerecon.local.stages.loop import loop_args
from telerecon.options import Gain, opt

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.local.observers import Observer


@dataclass
class ProposedConfig:
    """The gains of eq. 16.  ``alpha`` weighs the angle error of r_d for every method
    that corrects with it (``twin``, ``cascade`` and ``adaptive`` read it too)."""

    Kp: Gain = opt(20.0, "gain of the predictive observer (1/s; one value or one per joint)")
    alpha: Gain = opt(0.4, "weight of the angle error in r_d (1/s)")


CONFIG = ProposedConfig


def observer(method: str) -> Callable[[Build], Observer]:
    """The factory of the compiled loop's ``method`` with ``local.Kp`` (``hgp``'s too)."""

    def make(b: Build) -> Observer:
        from telerecon.local.observers import Observer

        cfg, s = b.cfg, b.cfg.sim
        return Observer(method, b.model, cfg.delay_steps, s.dt, s.q0, s.qd0,
                        Kp=cfg.local.Kp, **loop_args(b))

    return make


# Okabe & Ito's palette (telerecon/palette.py)
# (the SMDO's k, for its torque estimate: loop_args)
STAGES = (Stage("proposed", observer("proposed"), color=(0, 114, 178), reads=("smdo",)),  # blue
          Stage("no_torque", observer("no_torque"), color=(213, 94, 0),  # vermillion
                reads=("smdo",)))
