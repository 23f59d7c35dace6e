"""``adaptive`` with whole bodies (``"inertial"``, ``"payload"``): the projection of the
RLS estimate onto the rigid arms in the RLS's metric, and the estimates a run gives
(every one a rigid arm's)."""

import mujoco
import numpy as np
import pytest

from telerecon.config import load_scenario
from telerecon.engine import observe, simulate_remote
from telerecon.local import adaptive as A
from telerecon.local.adaptive import true_parameters
from telerecon.robot.mjregressor import (
    NB,
    MjcfParameters,
    consistent,
    merged_vector,
    pseudo_inertia,
)


def _arm7():
    return MjcfParameters(mujoco.MjModel.from_xml_path("assets/arm7.xml"))


def _pseudo(p, off=0):
    J = np.empty((4, 4))
    pseudo_inertia(np.asarray(p, float), off, J)
    return J


def _problem(seed):
    """A projection problem of two arm7 bodies, one armature and one stiffness: an
    information matrix with eigenvalues over seven decades (as an RLS's, excited in
    some directions, not in others) and a raw estimate that is not a rigid arm's."""
    p = _arm7()
    rho0 = np.r_[p.nominal[NB:3 * NB], 0.02, 40.0]
    scale = np.r_[p.scale()[NB:3 * NB], 0.02, 40.0]
    n = len(rho0)
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    Lam = Q @ np.diag(10.0 ** rng.uniform(-2, 5, n)) @ Q.T
    traw = rho0 / scale + rng.normal(size=n) * 0.3
    traw[3 + 1] = 4.0 * traw[4 + 1]  # I_xx > I_yy + I_zz: body 1 is not a body
    traw[-2] = -0.5  # a negative armature
    kind = np.r_[np.full(2 * NB, 2), 1, 0].astype(np.int64)
    starts = np.array([0, NB], np.int64)
    base = np.r_[A.EPS * rho0[:2 * NB], 0.0, 0.0]
    unit = np.array([_pseudo(e) for e in np.eye(NB)])
    return traw, Lam, rho0, scale, kind, starts, base, unit


def _cost(t, traw, Lam):
    return (t - traw) @ Lam @ (t - traw)


def _is_rigid_arm(rho, base):
    """Every body of rho above its margin (J - J(base) positive definite), the armature
    above 0."""
    for s in (0, NB):
        J = _pseudo(rho, s)
        if not (consistent(rho, s, 0.0) and np.linalg.eigvalsh(J - _pseudo(base, s)).min() > 0):
            return False
    return rho[-2] > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_projection_is_the_one_least_squares_rigid_arm(seed):
    """From the nominal and from two other rigid arms (a convex problem: one minimum)
    the projection lands on the same rigid arm, at a cost below the bisection's (the
    line towards the raw estimate, as far as it stays a rigid arm's), and every
    answer on the way is a rigid arm's."""
    traw, Lam, rho0, scale, kind, starts, base, unit = _problem(seed)
    rng = np.random.default_rng(10 + seed)
    t_nom = rho0 / scale
    ends = []
    for f in (np.ones(3), rng.uniform(0.3, 3.0, 3), rng.uniform(0.3, 3.0, 3)):
        x = t_nom * np.r_[np.repeat(f[:2], NB), f[2], 1.0]  # bodies scaled: rigid
        bar = np.array([np.inf])
        t = np.empty(len(traw))
        for _ in range(40):
            A._project(traw, Lam, x, bar, kind, starts, base, scale, unit, t_nom, t)
            assert _is_rigid_arm(t * scale, base)
        ends.append((_cost(t, traw, Lam), t.copy()))
    costs = [c for c, _ in ends]
    np.testing.assert_allclose(costs, costs[0], rtol=1e-6)
    for _, t in ends[1:]:
        np.testing.assert_allclose(t, ends[0][1], rtol=0, atol=1e-4 * np.abs(t).max())
    lo_t, hi_t = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo_t + hi_t)
        if _is_rigid_arm((t_nom + mid * (traw - t_nom)) * scale, base):
            lo_t = mid
        else:
            hi_t = mid
    bisected = _cost(t_nom + lo_t * (traw - t_nom), traw, Lam)
    assert costs[0] < 0.5 * bisected


def test_a_raw_estimate_that_is_a_rigid_arm_is_its_own_projection():
    traw, Lam, rho0, scale, kind, starts, base, unit = _problem(0)
    traw = rho0 / scale * 1.1
    x, t, bar = rho0 / scale, np.empty(len(traw)), np.array([np.inf])
    A._project(traw, Lam, x, bar, kind, starts, base, scale, unit, rho0 / scale, t)
    np.testing.assert_array_equal(t, traw)
    # the next start: a thousandth of the way to the centre given (here the nominal)
    np.testing.assert_allclose(x, traw + A.CENTRE * (rho0 / scale - traw), rtol=1e-15)


@pytest.fixture(scope="module")
def arm7_inertial():
    cfg = load_scenario("arm7_hard", {"sim.T": 12.0, "local.methods": ["twin", "adaptive"],
                                      "local.adaptive_parameters": "inertial"}).config
    remote = simulate_remote(cfg)
    return cfg, remote, observe(cfg, remote)


def test_every_inertial_estimate_along_a_run_is_a_rigid_arm(arm7_inertial):
    """Each step's model in use on arm7_hard: every body's pseudo-inertia positive
    definite (above the margin), every armature at least 0, every stiffness above 0;
    and the estimate does leave the nominal (the bodies' ten move, not just their
    scale)."""
    cfg, _, out = arm7_inertial
    pis = out.params["adaptive"]
    p = MjcfParameters(mujoco.MjModel.from_xml_path("assets/arm7.xml"))
    nb = len(p.bodies)
    rows = pis[::50]
    for blk in range(nb):
        J = np.array([_pseudo(r, NB * blk) for r in rows])
        J0 = _pseudo(rows[0], NB * blk)  # the nominal body (the run's first row)
        # J - EPS J0 positive semidefinite to rounding (the answer may be on the margin,
        # as the minimum is), so J itself positive definite with EPS J0's eigenvalues
        size = np.abs(J).max()
        assert np.linalg.eigvalsh(J - A.EPS * J0).min() > -1e-12 * size
        assert np.linalg.eigvalsh(J).min() > 0.999 * A.EPS * np.linalg.eigvalsh(J0).min()
    assert rows[:, NB * nb:NB * nb + p.nv].min() >= 0
    assert rows[:, NB * nb + p.nv:].min() > 0
    # the nominal is 0.8 of the truth: masses move up by about 1.25, not all alike
    m = pis[-1, 0:NB * nb:NB] / pis[0, 0:NB * nb:NB]
    assert np.abs(m - 1).max() > 0.1
    ratios = pis[-1, :NB * nb] / np.where(pis[0, :NB * nb] != 0, pis[0, :NB * nb], np.nan)
    assert np.nanstd(ratios) > 0.01  # not one scale per body


def test_inertial_beats_the_twin_on_arm7_hard(arm7_inertial):
    """[2d, T] of a 12 s run: 0.022 of the twin's when written (the bisection's model
    in use stopped at the edge of the rigid arms and was worse than the twin)."""
    cfg, remote, out = arm7_inertial
    k = 2 * cfg.delay_steps
    err = {m: np.sum((remote.q[k:] - out.x1[m][k:]) ** 2) for m in out.x1}
    assert err["adaptive"] < 0.1 * err["twin"]


def test_the_truth_of_a_payload_is_the_flange_with_the_payload_welded_on():
    """arm7_real.xml's payload (0.35 kg, centre (0.03, 0, -0.08) in the flange's frame) is
    a body with no joint: merged into the flange, as the nominal arm7 identifies it."""
    cfg = load_scenario("arm7_real", {"local.adaptive_parameters": "payload"}).config
    truth = true_parameters(cfg)
    real = mujoco.MjModel.from_xml_path("assets/arm7_real.xml")
    flange = real.body("flange").id
    assert len(truth) == NB + 2 * 7
    np.testing.assert_allclose(truth[0], real.body_mass[flange] + 0.35, rtol=1e-12)
    np.testing.assert_allclose(truth[1:4], [0.35 * 0.03, 0.0, -0.001 - 0.35 * 0.08],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(truth[NB:NB + 7], real.dof_armature, rtol=0)
    # with nothing welded on, the merged parameters are the model's own
    p = _arm7()
    np.testing.assert_allclose(merged_vector(p.model), p.nominal, rtol=0, atol=1e-15)
