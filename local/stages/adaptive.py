"""``adaptive``: the twin on a model and PD stiffnesses it identifies online from the
delayed stream (beyond the paper; local/adaptive.py, whose kernels and MuJoCo regressor
are imported only when one is built)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from telerecon.local.registry import Build, Stage
from telerecon.local.stages.loop import commanded, loop_args
from telerecon.local.stages.twin import believed_pd
from telerecon.options import ConfigError, opt, shown

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config
    from telerecon.local.adaptive import AdaptiveTwin

#: what ``adaptive`` identifies (``local.adaptive_parameters``): the one list of its
#: names, which the observer checks against too (local/adaptive.py)
AdaptiveParameters = Literal["scale", "inertial", "payload", "friction"]


@dataclass
class AdaptiveConfig:
    """Its recursive least squares and what it identifies."""

    adaptive_gain: float = opt(100.0, "adaptive: RLS start covariance, relative to the nominal "
                               "parameters (0 = identification off: the twin)")
    adaptive_forgetting: float = opt(0.9995, "adaptive: RLS forgetting factor per update "
                                     "time (local.adaptive_every), in (0, 1]")
    adaptive_every: int = opt(10, "adaptive: steps of the remote's clock between "
                              "identification updates")
    adaptive_filter: float = opt(20.0, "adaptive: bandwidth of the regression's low-pass "
                                 "filter (1/s)")
    adaptive_reanchor: bool = opt(True, "adaptive: recompute the twin's present from the "
                                  "newest sample when the identified model has moved")
    adaptive_parameters: AdaptiveParameters = opt(
        "scale", "what adaptive identifies (with the PD stiffnesses): \"scale\" one scale per "
        "body of an MJCF arm (mass, first moment and inertia together), with the armatures; "
        "\"inertial\" each MJCF body's ten inertial parameters, the least-squares estimate "
        "among rigid bodies (a projection in the RLS's metric), with the armatures (the "
        "two-link arm: its five base parameters with either); \"payload\" (MJCF arm only) "
        "the last body's ten, the others nominal, with the armatures; \"friction\" each "
        "joint's viscous b (N m s/rad) and Coulomb f (N m) friction, which the twin then "
        "carries, after the two-link arm's five base parameters or an MJCF arm's "
        "\"payload\" parameters")


CONFIG = AdaptiveConfig


def validate(cfg: Config) -> None:
    """The RLS's gain, forgetting, update interval and filter are in range."""
    a = cfg.local
    if not (math.isfinite(a.adaptive_gain) and a.adaptive_gain >= 0):
        raise ConfigError(f"local.adaptive_gain must be finite and non-negative, got "
                          f"{shown(a.adaptive_gain)}")
    if not 0 < a.adaptive_forgetting <= 1:
        raise ConfigError(f"local.adaptive_forgetting must be in (0, 1], got "
                          f"{shown(a.adaptive_forgetting)}")
    if a.adaptive_every < 1:
        raise ConfigError(f"local.adaptive_every must be at least 1, got "
                          f"{shown(a.adaptive_every)}")
    if not (math.isfinite(a.adaptive_filter) and a.adaptive_filter > 0):
        raise ConfigError(f"local.adaptive_filter must be positive, got "
                          f"{shown(a.adaptive_filter)}")


def make(b: Build) -> AdaptiveTwin:
    # imported here: its kernels and MuJoCo regressor cost a run that does not use it
    from telerecon.local.adaptive import AdaptiveTwin
    from telerecon.robot import TwoLinkModel
    from telerecon.robot.regressor import TwoLinkBaseModel

    cfg, loc, s, model = b.cfg, b.cfg.local, b.cfg.sim, b.model
    base = TwoLinkBaseModel.of(model) if isinstance(model, TwoLinkModel) else model
    return AdaptiveTwin(base, cfg.delay_steps, s.dt, s.q0, s.qd0,
                        gain=loc.adaptive_gain, forgetting=loc.adaptive_forgetting,
                        every=loc.adaptive_every, filter_rate=loc.adaptive_filter,
                        parameters=loc.adaptive_parameters, reanchor=loc.adaptive_reanchor,
                        Kp=loc.twin_Kp, **loop_args(b), pd=believed_pd(cfg, model.n),
                        reference=commanded(b))


# the twin that learns: a dark purple, 25 (CIELAB, every vision) from every colour of
# the palette (telerecon/palette.py)
STAGES = (Stage("adaptive", make, color=(68, 0, 85), identifies=True,
                reads=("smdo", "controller", "reference")),)
