"""``twin``: the nominal model under the remote's PD law and the commanded reference,
corrected by the delayed error (beyond the paper; local/observers.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from telerecon.local.registry import Build, Stage
from telerecon.local.stages.loop import commanded, loop_args
from telerecon.options import ConfigError, Gain, opt, shown

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config
    from telerecon.local.observers import Observer
    from telerecon.remote.pd import PDLaw


@dataclass
class TwinConfig:
    """Its correction gain, and the remote's PD law as the local side believes it
    (``adaptive`` and a predicted ``cascade`` read them too)."""

    twin_Kp: Gain = opt(1.0, "twin: gain of its delayed-error correction (1/s)")
    # [] (not a number) is "no belief given": the true gains, so every existing
    # config keeps its numbers bit for bit
    assumed_kp: Gain = opt([], "twin, adaptive: the remote's PD stiffness the local side "
                           "believes (N m/rad; one value or one per joint); [] = controller.kp")
    assumed_kd: Gain = opt([], "twin, adaptive: the remote's PD damping the local side "
                           "believes (N m s/rad; one value or one per joint); [] = controller.kd")


CONFIG = TwinConfig


def validate(cfg: Config) -> None:
    """The believed gains are finite, non-negative, and one or one per joint (or [])."""
    n = len(cfg.sim.q0)
    for key in ("assumed_kp", "assumed_kd"):
        v = getattr(cfg.local, key)
        vals = v if isinstance(v, list) else [v]
        if not all(math.isfinite(x) and x >= 0 for x in vals):
            raise ConfigError(f"local.{key} must be finite and non-negative, got {shown(v)}")
        if isinstance(v, list) and len(v) not in (0, 1, n):
            raise ConfigError(f"local.{key} has {len(v)} values for {n} joints "
                              "(one value, one per joint, or [] for the remote's own)")


def believed_pd(cfg: Config, n: int) -> PDLaw:
    """The remote PD law as the local side believes it: ``local.assumed_kp/kd``.

    An empty list (the default) is the remote's true gain, ``controller.kp/kd``.
    """
    from telerecon.remote.pd import PDLaw

    kp, kd = cfg.local.assumed_kp, cfg.local.assumed_kd
    kp = cfg.controller.kp if isinstance(kp, list) and not kp else kp
    kd = cfg.controller.kd if isinstance(kd, list) and not kd else kd
    return PDLaw(kp, kd, n)


def make(b: Build) -> Observer:
    from telerecon.local.observers import Observer

    cfg, s = b.cfg, b.cfg.sim
    return Observer("twin", b.model, cfg.delay_steps, s.dt, s.q0, s.qd0, Kp=cfg.local.twin_Kp,
                    **loop_args(b), pd=believed_pd(cfg, b.model.n), reference=commanded(b))


# the remote's PD law (its true gains where none is believed) and the commanded reference
STAGES = (Stage("twin", make, color=(204, 121, 167),  # Okabe-Ito reddish purple
                reads=("smdo", "controller", "reference")),)
