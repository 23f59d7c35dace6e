import numpy as np
import pytest

from telerecon.config import Config, apply_overrides


@pytest.fixture
def short_cfg() -> Config:
    """The compare setting on a 6 s horizon, without gravity."""
    return apply_overrides(Config(), {"sim.T": 6.0, "sim.gravity": 0.0, "channel.delay": 1.0,
                                      "local.Kp": 1.0})


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
