"""The remote side: the MuJoCo plant under PD control and the torque estimator."""

from remote.plant import LaggedReference, PaperReference, Plant, PlantChunk, SinesReference
from remote.smdo import SMDO, SmdoChunk

__all__ = ["SMDO", "LaggedReference", "PaperReference", "Plant", "PlantChunk", "SinesReference",
           "SmdoChunk"]
