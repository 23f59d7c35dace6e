"""The robot model shared by the remote and the local side."""

from robot.dynamics import Dynamics, MujocoModel, TwoLinkModel
from robot.mjcf import compile_model, load_spec, resolve_mjcf, two_link_spec

__all__ = [
    "Dynamics",
    "MujocoModel",
    "TwoLinkModel",
    "compile_model",
    "load_spec",
    "resolve_mjcf",
    "two_link_spec",
]
