"""The observers' (and the SMDO's) model of the arm, from a scenario's ``[nominal]`` table."""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco

from telerecon.robot.dynamics import Dynamics, MujocoModel, TwoLinkModel
from telerecon.robot.mjcf import (
    check_bodies,
    compile_model,
    is_two_link,
    load_spec,
    scale_masses,
    two_link_spec,
)

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config

#: the two-link arm's nominal parameters: the keys that describe only that arm
TWO_LINK_KEYS = ("m_a", "m_b", "l_a", "l_b")
#: how a MuJoCo-computed nominal model evaluates its dynamics
#: (:class:`~telerecon.robot.dynamics.MujocoModel`); "forward" is the full mj_forward,
#: the same numbers at about 1.6 times the cost
EVALUATION = "auto"


def nominal_mjcf(cfg: Config) -> str:
    """The MJCF the local side's model of the arm comes from: ``nominal.mjcf``, or the
    remote's ``robot.mjcf`` when it is "" (the default).

    ``cfg`` may be a config or the remote's view of one (it has ``nominal`` and
    ``robot``).  With ``nominal.mjcf`` set, the remote's file is not read.
    """
    return cfg.nominal.mjcf or cfg.robot.mjcf


def build_nominal(cfg: Config) -> Dynamics:
    """The nominal model of ``cfg`` (perturbed through MjSpec for the ``mujoco`` backend).

    It is built from :func:`nominal_mjcf` (``nominal.mjcf``, else ``robot.mjcf``),
    with the perturbations below on top of that file.  For the two-link arm,
    ``m_a ... l_b`` set its masses (kg) and lengths (m); for any MJCF,
    ``mass_scale`` and ``body_mass_scale`` scale masses and inertias.  Joint
    limits are left out of the observers' model (they would act on the
    estimate, not on the robot).  Raises ``ValueError`` for a combination that
    does not fit the robot.
    """
    from telerecon.config import NominalConfig

    n = cfg.nominal
    mjcf = nominal_mjcf(cfg)
    spec = load_spec(mjcf)
    two = is_two_link(spec)
    defaults = NominalConfig()
    if not two and any(getattr(n, k) != getattr(defaults, k) for k in TWO_LINK_KEYS):
        raise ValueError("nominal.m_a, m_b, l_a, l_b describe the two-link arm; for "
                         f"{mjcf} use nominal.mass_scale or nominal.body_mass_scale")
    if n.backend == "analytic":
        if not two:
            raise ValueError(f"nominal.backend = 'analytic' is the two-link arm's model; "
                             f"{mjcf} needs nominal.backend = 'mujoco'")
        f = n.body_mass_scale
        check_bodies(f, ("link_a", "link_b"))  # the analytic model's two bodies
        return TwoLinkModel(n.m_a * n.mass_scale * f.get("link_a", 1.0),
                            n.m_b * n.mass_scale * f.get("link_b", 1.0), n.l_a, n.l_b,
                            cfg.sim.gravity)
    if two:
        spec = two_link_spec(mjcf, n.m_a, n.m_b, n.l_a, n.l_b)
    if n.mass_scale != 1.0 or n.body_mass_scale:
        spec = scale_masses(spec, n.mass_scale, n.body_mass_scale)
    model = compile_model(spec, cfg.sim.gravity, cfg.sim.dt)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return MujocoModel(model, EVALUATION)
