"""The remote side: the MuJoCo plant under a PD law, the references, and the torque estimator.

``plant`` (MuJoCo under a zero-order-hold PD law with a seeded disturbance),
``pd`` (that PD law, which the local twin and cascade model too),
``reference`` (what the local side commands: the paper's, sines, a recorded
file), ``smdo`` (the super-twisting torque observer) and ``pipeline`` (the
remote side assembled from a scenario).  Names load on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from telerecon._lazy import lazy_names

_NAMES = {
    "FileReference": "telerecon.remote.reference",
    "LaggedReference": "telerecon.remote.reference",
    "PDLaw": "telerecon.remote.pd",
    "PaperReference": "telerecon.remote.reference",
    "Plant": "telerecon.remote.plant",
    "PlantChunk": "telerecon.remote.plant",
    "Reference": "telerecon.remote.reference",
    "RemoteChunk": "telerecon.remote.pipeline",
    "RemotePipeline": "telerecon.remote.pipeline",
    "SMDO": "telerecon.remote.smdo",
    "SinesReference": "telerecon.remote.reference",
    "SmdoChunk": "telerecon.remote.smdo",
    "commanded_reference": "telerecon.remote.pipeline",
    "load_reference_file": "telerecon.remote.reference",
    "read_reference_file": "telerecon.remote.reference",
    "sent_reference": "telerecon.remote.pipeline",
}
__all__ = ["FileReference", "LaggedReference", "PDLaw", "PaperReference", "Plant", "PlantChunk",
           "Reference", "RemoteChunk", "RemotePipeline", "SMDO", "SinesReference", "SmdoChunk",
           "commanded_reference", "load_reference_file", "read_reference_file",
           "sent_reference"]
__getattr__ = lazy_names(__name__, _NAMES)

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.remote.pd import PDLaw
    from telerecon.remote.pipeline import (
        RemoteChunk,
        RemotePipeline,
        commanded_reference,
        sent_reference,
    )
    from telerecon.remote.plant import Plant, PlantChunk
    from telerecon.remote.reference import (
        FileReference,
        LaggedReference,
        PaperReference,
        Reference,
        SinesReference,
        load_reference_file,
        read_reference_file,
    )
    from telerecon.remote.smdo import SMDO, SmdoChunk
