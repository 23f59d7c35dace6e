"""A run's recording, read back from the .rrd with the real Rerun SDK."""

import json
import subprocess
import sys

import numpy as np
import pytest

from scenarios import rrread


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "compare.rrd"
    out = subprocess.run([sys.executable, "-m", "scenarios", "run", "compare", "--set",
                          "sim.T=5", "--set", "log.every=1", "--json", "--save", str(path)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return path, json.loads(out.stdout)


def test_file_verifies_and_holds_a_blueprint(saved):
    path, _ = saved
    code, line = rrread.verify(path)
    assert code == 0, line
    assert rrread.has_blueprint(path)
    assert not list(path.parent.glob(".*.partial"))


def test_every_series_is_there(saved):
    path, _ = saved
    entities = set(rrread.entity_paths(path))
    expected = {"/remote/q", "/remote/qd", "/remote/q_ref", "/remote/tau", "/smdo/tau_hat",
                "/smdo/eta_hat", "/smdo/e2", "/channel/q_d", "/channel/qd_d", "/channel/eta_d"}
    for m in ("proposed", "no_torque", "hgp"):
        expected |= {f"/local/{m}/{s}" for s in ("x1", "x2", "eps1", "eps2")}
    assert expected <= entities


def test_logged_series_reproduce_the_reported_ise(saved):
    path, data = saved
    t, q = rrread.read_scalars(path, "remote/q")
    assert len(t) == 5000 and q.shape == (5000, 2)
    np.testing.assert_allclose(t, np.arange(5000) * 0.001, atol=1e-12)
    np.testing.assert_allclose(q[0], [0.1, 0.1])
    for m in ("proposed", "no_torque", "hgp"):
        _, x1 = rrread.read_scalars(path, f"local/{m}/x1")
        ise = float(np.sum((q - x1) ** 2) * 0.001)
        assert ise == pytest.approx(data["metrics"][m]["ise_q"], rel=1e-12)


def test_delayed_sample_starts_at_d_and_is_q_shifted(saved):
    path, _ = saved
    t, q = rrread.read_scalars(path, "remote/q")
    td, qd = rrread.read_scalars(path, "channel/q_d")
    assert td[0] == pytest.approx(1.0)
    np.testing.assert_array_equal(qd, q[: len(qd)])
