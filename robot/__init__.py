"""The robot model shared by the remote and the local side."""

from telerecon.robot.dynamics import Dynamics, MujocoModel, TwoLinkModel, per_joint
from telerecon.robot.mjcf import (
    compile_model,
    is_two_link,
    load_spec,
    resolve_mjcf,
    scale_masses,
    two_link_spec,
)

__all__ = [
    "Dynamics",
    "MujocoModel",
    "TwoLinkModel",
    "compile_model",
    "is_two_link",
    "scale_masses",
    "per_joint",
    "load_spec",
    "resolve_mjcf",
    "two_link_spec",
]
