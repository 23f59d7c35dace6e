"""``adaptive`` with whole bodies (``"inertial"``, ``"payload"``): the projection of the
RLS estimate onto the rigid arms in the RLS's metric, and the estimates a run gives
(every one a rigid arm's)."""

import mujoco
import numpy as np
import pytest
from conftest import assert_observe_chunking_invariant

from telerecon.cache import remote_key
from telerecon.config import load_scenario
from telerecon.engine import observe, simulate_remote
from telerecon.local import adaptive as A
from telerecon.local.adaptive import true_parameters
from telerecon.local.pipeline import LocalPipeline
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
    # the armature above 0 (one linear constraint), then the bodies' blocks
    con = (np.array([[2 * NB, -1, -1]]), np.array([[1.0, 0.0, 0.0]]), np.zeros(1))
    starts = np.array([0, NB], np.int64)
    base = np.r_[A.EPS * rho0[:2 * NB], 0.0, 0.0]
    unit = np.array([_pseudo(e) for e in np.eye(NB)])
    return traw, Lam, rho0, scale, con, starts, base, unit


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
    traw, Lam, rho0, scale, con, starts, base, unit = _problem(seed)
    rng = np.random.default_rng(10 + seed)
    t_nom = rho0 / scale
    ends = []
    for f in (np.ones(3), rng.uniform(0.3, 3.0, 3), rng.uniform(0.3, 3.0, 3)):
        x = t_nom * np.r_[np.repeat(f[:2], NB), f[2], 1.0]  # bodies scaled: rigid
        bar = np.array([np.inf])
        t = np.empty(len(traw))
        for _ in range(40):
            A._project(traw, Lam, x, bar, *con, starts, base, scale, unit, t_nom, t)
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
    traw, Lam, rho0, scale, con, starts, base, unit = _problem(0)
    traw = rho0 / scale * 1.1
    x, t, bar = rho0 / scale, np.empty(len(traw)), np.array([np.inf])
    A._project(traw, Lam, x, bar, *con, starts, base, scale, unit, rho0 / scale, t)
    np.testing.assert_array_equal(t, traw)
    # the next start: a thousandth of the way to the centre given (here the nominal)
    np.testing.assert_allclose(x, traw + A.CENTRE * (rho0 / scale - traw), rtol=1e-15)


@pytest.fixture(scope="module")
def arm7_inertial():
    """arm7_hard on 8 s (was 12 s: the bodies' estimates have moved by then, their masses by
    0.35 of the nominal on 8 s as on 12 s)."""
    cfg = load_scenario("arm7_hard", {"sim.T": 8.0, "local.methods": ["twin", "adaptive"],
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
    """[2d, T] of an 8 s run: 0.034 of the twin's (0.022 on 12 s when written; the
    bisection's model in use stopped at the edge of the rigid arms and was worse than
    the twin)."""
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


@pytest.fixture(scope="module")
def arm7_real_remote():
    """arm7_real's remote on 8 s, simulated once for both kinds of parameters below."""
    cfg = load_scenario("arm7_real", {"sim.T": 8.0}).config
    return cfg, simulate_remote(cfg)


@pytest.fixture(scope="module", params=["payload", "friction"])
def arm7_real_run(request, arm7_real_remote):
    cfg = load_scenario("arm7_real", {"sim.T": 8.0, "local.methods": ["twin", "adaptive"],
                                      "local.adaptive_parameters": request.param}).config
    base, remote = arm7_real_remote
    assert remote_key(cfg) == remote_key(base)  # local keys only: the same plant run
    lp = LocalPipeline(cfg)
    out = lp.step(remote.slice(slice(0, cfg.steps)))
    return request.param, cfg, remote, out, lp.observers["adaptive"]


def test_the_payload_estimate_moves_to_arm7_reals_payload(arm7_real_run):
    """arm7_real (8 s): the vendor's flange is 0.05 kg, the real one carries 0.35 kg more,
    its centre 0.08 m down the tool axis.  The estimate's mass and first moment move
    most of the way, and every other body stays the vendor's, exactly.  When written:
    mass 0.352 / 0.368 (payload / friction) against 0.40, first moment's error 0.31 /
    0.17 of the nominal's."""
    kind, cfg, _, out, ad = arm7_real_run
    est = out.params["adaptive"]
    truth = true_parameters(cfg)
    nominal = est[0]
    assert abs(est[-1, 0] - truth[0]) < 0.15 * abs(nominal[0] - truth[0])
    h = np.linalg.norm(est[-1, 1:4] - truth[1:4]) / np.linalg.norm(nominal[1:4] - truth[1:4])
    assert h < (0.4 if kind == "payload" else 0.25)
    # every estimate along the way: the flange plus payload a rigid body above its margin
    rows = est[::50]
    J0 = _pseudo(nominal)
    assert all(np.linalg.eigvalsh(_pseudo(r) - A.EPS * J0).min() > -1e-12 for r in rows)
    assert rows[:, NB:].min() >= 0  # armatures (and friction) at least 0
    # the other bodies: the twin's model has them at the vendor's fields, bit for bit
    vendor = mujoco.MjModel.from_xml_path("assets/arm7.xml")
    twin = ad.model.model
    last = ad.ident.params.bodies[-1]
    assert not np.array_equal(twin.body_mass[last], vendor.body_mass[last])
    for b in ad.ident.params.bodies[:-1]:
        assert twin.body_mass[b] == vendor.body_mass[b]
        np.testing.assert_array_equal(twin.body_ipos[b], vendor.body_ipos[b])
        np.testing.assert_array_equal(twin.body_inertia[b], vendor.body_inertia[b])


def test_the_joints_coulomb_friction_comes_out_and_the_twin_carries_it(arm7_real_run):
    """With "friction" on arm7_real: the proximal joints' Coulomb f within 40 % of the
    remote's frictionloss (0.10, 0.25, 0.05, 0.12 N m; 0.115, 0.188, 0.063, 0.086 when
    written), and from 2d on the twin on it predicts the arm 10 times better than the
    twin on the vendor's model (0.10 when written; "payload" without friction 0.41)."""
    kind, cfg, remote, out, _ = arm7_real_run
    k = 2 * cfg.delay_steps
    err = {m: np.sum((remote.q[k:] - out.x1[m][k:]) ** 2) for m in out.x1}
    if kind == "payload":
        assert err["adaptive"] < 0.6 * err["twin"]
        return
    assert err["adaptive"] < 0.15 * err["twin"]
    n = 7
    est, truth = out.params["adaptive"][-1], true_parameters(cfg)
    f = slice(NB + 2 * n, NB + 3 * n)
    np.testing.assert_allclose(est[f][:4], truth[f][:4], rtol=0.4)
    assert np.all(est[NB + n:NB + 3 * n] >= 0)


def test_an_mjcf_model_with_friction_integrates_u_minus_the_friction():
    """MujocoModel(friction=V0): its compiled accel is MuJoCo's at u - b qd - f tanh(qd/V0),
    set in place; its clone keeps the friction; without it the accel is MuJoCo's own."""
    from telerecon.robot.dynamics import MujocoModel, mujoco_accel
    m = mujoco.MjModel.from_xml_path("assets/arm7.xml")
    plain, fr = MujocoModel(m), MujocoModel(m, friction=0.02)
    assert plain.accel_kernel[0] is mujoco_accel
    rng = np.random.default_rng(4)
    b, f = rng.uniform(0, 0.5, 7), rng.uniform(0, 0.3, 7)
    fr.set_friction(b, f)
    q, qd, u = rng.normal(size=(3, 7))
    want, got, twin = np.empty(7), np.empty(7), np.empty(7)
    fn, p = plain.accel_kernel
    fn(q, qd, u - b * qd - f * np.tanh(qd / 0.02), p, want)
    fn, p = fr.accel_kernel
    fn(q, qd, u, p, got)
    np.testing.assert_array_equal(got, want)
    clone = fr.clone()  # kept: its params are addresses into its own MjData
    fn, p = clone.accel_kernel
    fn(q, qd, u, p, twin)
    np.testing.assert_array_equal(twin, want)
    np.testing.assert_allclose(fr.accel_batch(q[None], qd[None], u[None])[0], want, rtol=1e-14)
    np.testing.assert_allclose(fr.bias(q, qd), plain.bias(q, qd) + b * qd
                               + f * np.tanh(qd / 0.02), rtol=1e-13)


def test_every_value_of_adaptive_parameters_is_described_and_a_wrong_one_is_one_line(cli):
    """``telerecon keys`` names each value of the one list (config.AdaptiveParameters); a
    near miss is status 2, one stderr line that suggests the value meant."""
    import typing

    from telerecon.config import AdaptiveParameters
    out = cli("keys")
    assert out.returncode == 0
    line = next(x for x in out.stdout.splitlines() if x.startswith("local.adaptive_parameters"))
    for v in typing.get_args(AdaptiveParameters):
        assert f'"{v}"' in line.split(None, 3)[3]  # in the meaning, not just the type
    bad = cli("run", "arm7_hard", "--headless", "--set", "local.adaptive_parameters=payloads")
    assert bad.returncode == 2 and bad.stdout == ""
    assert len(bad.stderr.splitlines()) == 1 and "did you mean 'payload'" in bad.stderr


def test_a_payload_on_the_two_link_arm_is_an_error():
    cfg = load_scenario("hard", {"local.methods": ["adaptive"],
                                 "local.adaptive_parameters": "payload"}).config
    with pytest.raises(ValueError, match="payload on an MJCF arm only"):
        LocalPipeline(cfg)


#: arm3 with gravity on 4 s over a jittery link, the adaptive twin identifying
ARM3_JITTERY = {"sim.T": 4.0, "sim.gravity": 9.81, "nominal.mass_scale": 0.8,
                "channel.rate": 100, "channel.jitter": 0.05, "local.methods": ["adaptive"]}


@pytest.fixture(scope="module")
def arm3_remote():
    """ARM3_JITTERY's remote, simulated once for the three kinds below (a local key)."""
    cfg = load_scenario("arm3_ideal", ARM3_JITTERY).config
    return cfg, simulate_remote(cfg)


@pytest.mark.parametrize("kind", ["inertial", "payload", "friction"])
def test_whole_bodies_do_not_depend_on_the_chunking(kind, arm3_remote):
    """The projection's state (the information matrix, its last answer, the barrier's
    weight) carries from chunk to chunk: chunks of 777 steps give the one chunk's numbers
    bit for bit, over a jittery link."""
    cfg = load_scenario("arm3_ideal", {**ARM3_JITTERY,
                                       "local.adaptive_parameters": kind}).config
    base, remote = arm3_remote
    assert remote_key(cfg) == remote_key(base)
    assert_observe_chunking_invariant(cfg, remote, 777, "adaptive")
