"""What every observer of the compiled loop (local/observers.py) shares: no method of its own.

``local.torque_input`` is read by ``proposed``, ``no_torque``, ``hgp``, ``twin``,
``cascade`` and ``adaptive``; :func:`loop_args` gathers every setting the loop's
observers take from the config, :func:`commanded` and :func:`remote_pd` what the
model-based ones know of the remote.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from telerecon.options import opt

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.local.registry import Build
    from telerecon.remote.pd import PDLaw


@dataclass
class LoopConfig:
    """The torque the compiled loop's observers feed their model."""

    torque_input: Literal["eta", "tau"] = opt(
        "eta", "eta: k eta_hat_d (eq. 16); tau: M^-1(x1) tau_hat_d (Remark 3)")


CONFIG = LoopConfig


def loop_args(b: Build) -> dict[str, Any]:
    """The keyword arguments every :class:`~telerecon.local.observers.Observer` takes
    from the config: r_d's alpha, the SMDO's k, the high-gain predictor's gains, the
    torque input and the oldest sample kept (steps)."""
    from telerecon.local.pipeline import max_age_steps

    cfg, loc = b.cfg, b.cfg.local
    return dict(alpha=loc.alpha, k=cfg.smdo.k, theta=loc.hgp_theta, c1=loc.hgp_c1,
                c2=loc.hgp_c2, torque_input=loc.torque_input,
                max_age_steps=max_age_steps(cfg) if b.max_age is None else b.max_age)


def commanded(b: Build) -> Any:
    """What the local side itself commanded, as the remote receives it (the forward
    link's delay is the local side's own to know)."""
    from telerecon.remote.pipeline import commanded_reference

    return commanded_reference(b.cfg) if b.reference is None else b.reference


def remote_pd(b: Build) -> PDLaw:
    """The remote's PD law, its true gains (``controller.kp/kd``)."""
    from telerecon.remote.pd import PDLaw

    return PDLaw(b.cfg.controller.kp, b.cfg.controller.kd, b.model.n)
