"""``hgp``: the single-stage high-gain predictor for a delayed output (the paper's
reference [15]), in the compiled loop of local/observers.py."""

from __future__ import annotations

from dataclasses import dataclass

from telerecon.local.registry import Stage
from telerecon.local.stages.proposed import observer
from telerecon.options import Gain, opt


@dataclass
class HgpConfig:
    """Its gains theta, c1, c2 (a cascade of ``hgp`` stages reads them too)."""

    # the paper does not print it; 0.3 sits inside the range where it converges without
    # gravity at d = 1 and 2 s (it blows up from about 0.7 at d = 1 s and 0.5 at d = 2 s)
    hgp_theta: Gain = opt(0.3, "high-gain parameter of the predictor baseline (1/s)")
    hgp_c1: float = opt(2.0, "high-gain predictor coefficient c1")
    hgp_c2: float = opt(1.0, "high-gain predictor coefficient c2")


CONFIG = HgpConfig

STAGES = (Stage("hgp", observer("hgp"), color=(0, 158, 115), reads=("smdo",)),)  # bluish green
