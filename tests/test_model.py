"""The two dynamics implementations agree: analytic two-link vs MuJoCo from the MJCF."""

import mujoco
import numpy as np
import pytest

from telerecon.robot import MujocoModel, TwoLinkModel, compile_model, load_spec, two_link_spec

PAPER = (1.0, 0.5, 0.5, 0.5)
PERTURBED = (0.5, 0.3, 0.4, 0.4)


def _mujoco(params, g):
    spec = two_link_spec("two_link_arm.xml", *params) if params != PAPER else load_spec(
        "two_link_arm.xml")
    return MujocoModel(compile_model(spec, g, 0.001))


@pytest.mark.parametrize("params", [PAPER, PERTURBED], ids=["plant", "perturbed"])
@pytest.mark.parametrize("g", [9.81, 0.0])
def test_mass_matrix_and_bias_agree(params, g, rng):
    ana = TwoLinkModel(*params, g)
    mj = _mujoco(params, g)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-3, 3, 2)
        u = rng.uniform(-2, 2, 2)
        np.testing.assert_allclose(mj.mass_matrix(q), ana.mass_matrix(q), rtol=0, atol=1e-9)
        np.testing.assert_allclose(mj.bias(q, qd), ana.bias(q, qd), rtol=0, atol=1e-9)
        # forward dynamics through each model's own kernel
        np.testing.assert_allclose(mj.accel(q, qd, u), ana.accel(q, qd, u), rtol=1e-8, atol=1e-7)


def test_analytic_mass_matrix_is_the_papers(rng):
    m_a, m_b, l_a, l_b = PAPER
    model = TwoLinkModel(m_a, m_b, l_a, l_b, 9.81)
    q = rng.uniform(-3, 3, 2)
    M = model.mass_matrix(q)
    assert M[1, 1] == pytest.approx(m_b * l_b**2)
    assert M[0, 1] == M[1, 0] == pytest.approx(m_b * l_b**2 + m_b * l_a * l_b * np.cos(q[1]))
    # gravity at rest: G1 = (m_a + m_b) g l_a sin qa + m_b g l_b sin(qa + qb)
    G = model.bias(q, np.zeros(2))
    assert G[1] == pytest.approx(m_b * 9.81 * l_b * np.sin(q.sum()))


def test_batch_forms_match_pointwise(rng):
    model = TwoLinkModel(*PERTURBED, 9.81)
    q = rng.uniform(-3, 3, (20, 2))
    qd = rng.uniform(-3, 3, (20, 2))
    u = rng.uniform(-1, 1, (20, 2))
    acc = model.accel_batch(q, qd, u)
    M = model.mass_matrix_batch(q)
    for i in range(20):
        np.testing.assert_array_equal(M[i], model.mass_matrix(q[i]))
        expected = np.linalg.solve(model.mass_matrix(q[i]), u[i] - model.bias(q[i], qd[i]))
        np.testing.assert_allclose(acc[i], expected, rtol=1e-12, atol=1e-12)


def test_perturbed_spec_changes_the_model():
    mj = _mujoco(PERTURBED, 9.81)
    np.testing.assert_allclose(mj.model.body_mass[1:], [0.5, 0.3])
    np.testing.assert_allclose(mj.model.body_pos[2], [0, 0, -0.4])


def test_compiled_mujoco_batches_equal_the_bindings(rng):
    """M batches and arm kinematics go through MuJoCo's C API from numba; same bits as Python."""
    from telerecon.config import Config
    from telerecon.robot.mjc import address
    from telerecon.rrlog import ArmKinematics

    assert address("mj_fwdPosition") and address("mj_fullM") and address("mj_kinematics")
    mj = _mujoco(PERTURBED, 9.81)
    q = rng.uniform(-3, 3, (40, 2))
    batch = mj.mass_matrix_batch(q)
    for i in range(40):
        np.testing.assert_array_equal(batch[i], mj.mass_matrix(q[i]))
    kin = ArmKinematics(Config())
    pts = kin.points(q)
    for i in (0, 17, 39):
        kin.data.qpos[:] = q[i]
        mujoco.mj_kinematics(kin.model, kin.data)
        np.testing.assert_array_equal(pts[i, :2], kin.data.xpos[1:])
        np.testing.assert_array_equal(pts[i, 2], kin.data.site_xpos[kin.tip])
