"""``cascade``: m stages of the compiled loop, each bridging d/m (the paper's remedy for
large delays, its reference [39]; local/cascade.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from telerecon.local.registry import Build, Stage
from telerecon.local.stages.loop import commanded, loop_args, remote_pd
from telerecon.options import ConfigError, opt, shown

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config
    from telerecon.local.cascade import Cascade


@dataclass
class CascadeConfig:
    """How many stages, of what, fed with what."""

    cascade_stages: int = opt(4, "cascade: number of stages m, each bridging d/m; "
                              "at most d/sim.dt")
    cascade_stage: Literal["proposed", "hgp"] = opt(
        "proposed", "cascade: the structure of each stage")
    # held: every stage takes the torque that arrived (the paper's information);
    # predicted: every stage models the remote PD at its own time (twin stages;
    # cascade_stage is then not used)
    cascade_input: Literal["held", "predicted"] = opt(
        "held", "cascade: held, the torque that arrived; predicted, each stage models the PD")


CONFIG = CascadeConfig


def validate(cfg: Config) -> None:
    """At least one stage, and (when it runs) each bridging at least one step."""
    m = cfg.local.cascade_stages
    if m < 1:
        raise ConfigError(f"local.cascade_stages must be at least 1, got {shown(m)}")
    D = max(1, cfg.delay_steps)
    if "cascade" in cfg.local.methods and m > D:
        raise ConfigError(f"local.cascade_stages ({shown(m)}) must be at most "
                          f"channel.delay / sim.dt = {D}: each stage bridges at least one step")


def make(b: Build) -> Cascade:
    """A :class:`~telerecon.local.cascade.PredictedCascade` of twin stages, or a
    :class:`~telerecon.local.cascade.HeldCascade` of ``cascade_stage`` ones."""
    from telerecon.local.cascade import HeldCascade, PredictedCascade

    cfg, loc, s = b.cfg, b.cfg.local, b.cfg.sim
    if loc.cascade_input == "predicted":
        return PredictedCascade(loc.cascade_stages, b.model, cfg.delay_steps, s.dt, s.q0,
                                s.qd0, pd=remote_pd(b), reference=commanded(b), Kp=loc.twin_Kp,
                                **loop_args(b))
    return HeldCascade(loc.cascade_stages, loc.cascade_stage, b.model, cfg.delay_steps, s.dt,
                       s.q0, s.qd0, Kp=loc.Kp, **loop_args(b))


# predicted: the remote's PD law and the commanded reference, as the twin's
STAGES = (Stage("cascade", make, color=(86, 180, 233),  # Okabe-Ito sky blue
                reads=("smdo", "controller", "reference")),)
