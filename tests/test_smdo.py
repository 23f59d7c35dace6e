"""The sliding-mode disturbance observer recovers a torque it can track."""

import mujoco
import numpy as np
import pytest

from telerecon.remote import SMDO
from telerecon.robot import TwoLinkModel, compile_model, load_spec

DT = 0.001


@pytest.fixture(scope="module")
def synthetic():
    """The MuJoCo arm (under gravity, so it stays bounded) driven by a known smooth torque."""
    m = compile_model(load_spec("two_link_arm.xml"), 9.81, DT)
    d = mujoco.MjData(m)
    d.qpos[:] = [0.1, 0.1]
    n = 10_000
    t = np.arange(n) * DT
    tau = np.stack([0.3 * np.sin(0.5 * t), 0.1 * np.cos(0.5 * t)], axis=1)
    q, qd = np.empty((n, 2)), np.empty((n, 2))
    for i in range(n):
        q[i], qd[i] = d.qpos, d.qvel
        d.ctrl[:] = tau[i]
        mujoco.mj_step(m, d)
    return t, q, qd, tau


# Three gain sets that are the same observer: with z = k etahat, "printed" is
# z' = k (l3 sgn + l4 e1) - l5 z, "k_scaled" is z' = k^2 (l3 sgn + l4 e1) - k l5 z.
EQUIVALENT = [("printed", [2, 5, 5, 20, 0.5], 1.0), ("printed", [2, 5, 50, 200, 0.5], 0.1),
              ("k_scaled", [2, 5, 500, 2000, 5.0], 0.1)]


@pytest.mark.parametrize(("variant", "lam", "k"), EQUIVALENT)
def test_tracks_a_smooth_torque(synthetic, variant, lam, k):
    t, q, qd, tau = synthetic
    out = SMDO(TwoLinkModel(1, 0.5, 0.5, 0.5, 9.81), lam, k, variant, DT, [0, 0]).step(q, qd)
    late = t > 3.0
    rel = np.sqrt(np.mean((out.tau_hat - tau)[late] ** 2, axis=0) / np.mean(tau[late] ** 2, axis=0))
    assert np.all(rel < 0.03), rel  # the residual is the sgn chatter
    # and it is really estimating: at the start it has not converged yet
    assert np.abs(out.tau_hat[0] - tau[0]).max() > 0.09


def test_variants_are_the_same_observer_under_rescaled_gains(synthetic):
    _, q, qd, _ = synthetic
    model = TwoLinkModel(1, 0.5, 0.5, 0.5, 9.81)
    outs = [SMDO(model, lam, k, v, DT, [0, 0]).step(q, qd).tau_hat for v, lam, k in EQUIVALENT]
    np.testing.assert_allclose(outs[1], outs[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(outs[2], outs[0], rtol=0, atol=1e-9)


def test_printed_gains_lag(synthetic):
    """The paper's gains (l3 = 0.3) cannot follow this torque: a result, kept visible."""
    t, q, qd, tau = synthetic
    out = SMDO(TwoLinkModel(1, 0.5, 0.5, 0.5, 9.81), [0.3, 0.3, 0.3, 0.5, 0.5], 0.1, "printed",
               DT, [0, 0]).step(q, qd)
    late = t > 3.0
    assert np.abs(out.tau_hat - tau)[late].max() > 0.1 * np.abs(tau).max()


def test_chunking_does_not_change_the_estimate(synthetic):
    _, q, qd, _ = synthetic
    model = TwoLinkModel(1, 0.5, 0.5, 0.5, 9.81)
    one = SMDO(model, [2, 5, 5, 20, 0.5], 1.0, "printed", DT, [0, 0]).step(q, qd)
    sm = SMDO(model, [2, 5, 5, 20, 0.5], 1.0, "printed", DT, [0, 0])
    parts = [sm.step(q[a:b], qd[a:b]) for a, b in [(0, 1), (1, 500), (500, 10_000)]]
    np.testing.assert_array_equal(np.concatenate([p.tau_hat for p in parts]), one.tau_hat)
