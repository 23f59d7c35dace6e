"""The constant-delay channel delays exactly, whatever the chunking."""

import numpy as np
import pytest

from telerecon.channel import ConstantDelay, delay_steps


@pytest.mark.parametrize("D", [0, 1, 7, 250])
@pytest.mark.parametrize("chunks", [[1000], [1, 2, 3, 994], [100] * 10, [333, 1, 666]])
def test_delays_exactly(D, chunks, rng):
    x = rng.normal(size=(1000, 2))
    ch = ConstantDelay(D)
    outs = [ch.step({"x": part}) for part in np.split(x, np.cumsum(chunks)[:-1])]
    y = np.concatenate([o["x"] for o in outs])
    valid = np.concatenate([o["valid"] for o in outs])
    np.testing.assert_array_equal(valid, np.arange(1000) >= D)
    np.testing.assert_array_equal(y[D:], x[: 1000 - D])
    assert not y[:D].any()  # nothing arrived yet: zeros, never made-up data


def test_delay_steps_rejects_fractional_and_negative():
    assert delay_steps(2.0, 0.001) == 2000
    with pytest.raises(ValueError, match="multiple"):
        delay_steps(0.0015, 0.001)
    with pytest.raises(ValueError):
        delay_steps(-1.0, 0.001)
