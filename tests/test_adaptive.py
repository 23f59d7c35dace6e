"""The local side's belief about the remote (local.assumed_kp/kd) and the adaptive twin."""

import subprocess
import sys

import numpy as np
import pytest

from telerecon.config import apply_overrides, load_scenario
from telerecon.engine import observe, simulate_remote


@pytest.fixture(scope="module")
def hard_short():
    cfg = load_scenario("hard", {"sim.T": 6.0, "channel.delay": 1.0,
                                 "local.methods": ["twin"]}).config
    return cfg, simulate_remote(cfg)


def test_default_belief_is_the_true_gains_bit_for_bit(hard_short):
    cfg, remote = hard_short
    a = observe(cfg, remote)
    b = observe(apply_overrides(cfg, {"local.assumed_kp": cfg.controller.kp,
                                      "local.assumed_kd": [cfg.controller.kd] * 2}), remote)
    np.testing.assert_array_equal(a.x1["twin"], b.x1["twin"])
    np.testing.assert_array_equal(a.x2["twin"], b.x2["twin"])


@pytest.mark.parametrize("key", ["local.assumed_kp", "local.assumed_kd"])
def test_a_wrong_belief_changes_the_twin(hard_short, key):
    cfg, remote = hard_short
    true = cfg.controller.kp if key.endswith("kp") else cfg.controller.kd
    a = observe(cfg, remote)
    b = observe(apply_overrides(cfg, {key: [0.7 * true, 1.3 * true]}), remote)
    assert np.abs(a.x1["twin"] - b.x1["twin"]).max() > 1e-4


def test_keys_lists_the_beliefs():
    out = subprocess.run([sys.executable, "-m", "telerecon", "keys"], capture_output=True,
                         text=True, check=True).stdout
    for key in ("local.assumed_kp", "local.assumed_kd"):
        line = next(ln for ln in out.splitlines() if ln.startswith(key))
        assert "number or list" in line and "[]" in line and "believes" in line


@pytest.mark.parametrize(("value", "says"), [
    ("-1", "must be finite and non-negative"),
    ("[1,2,3]", "has 3 values for 2 joints"),
    ("nan", "must be a number"),
    ("[30, -2]", "must be finite and non-negative"),
    ("abc", "must be a number or a list of numbers"),
])
def test_bad_beliefs_are_one_line_errors(value, says, tmp_path):
    for key in ("local.assumed_kp", "local.assumed_kd"):
        p = subprocess.run([sys.executable, "-m", "telerecon", "run", "hard", "--headless",
                            "--set", f"{key}={value}"], capture_output=True, text=True,
                           cwd=tmp_path)
        assert p.returncode == 2
        assert p.stdout == ""
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("telerecon: error: ") and says in lines[0]
        assert key in lines[0]
        assert not any(tmp_path.iterdir())
