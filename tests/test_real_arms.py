"""The "real" arms (assets/arm7_real.xml, assets/two_link_real.xml): the nominal arm plus
only what it lacks (a payload, joint damping, Coulomb friction, another armature), and
they still track their references under the PD law."""

import mujoco
import numpy as np
import pytest

from telerecon.config import load_scenario
from telerecon.engine import simulate_remote
from telerecon.local.adaptive import true_parameters
from telerecon.robot.mjcf import load_spec

PAIRS = [("arm7.xml", "arm7_real.xml"), ("two_link_arm.xml", "two_link_real.xml")]
#: the PD gains proposed for the real seven-joint arm (arm7_hard's are
#: kp 40 80 20 40 5 6 2, kd 6 10 3 5 0.6 0.8 0.3): stiffer wrists against the payload
ARM7_REAL_KP = [60.0, 120.0, 30.0, 60.0, 12.0, 24.0, 10.0]
ARM7_REAL_KD = [8.0, 13.0, 4.0, 6.5, 1.0, 1.8, 0.8]


def _model(name: str) -> mujoco.MjModel:
    """The file as written: its own timestep, integrator and gravity."""
    return load_spec(name).compile()


def _joints(m: mujoco.MjModel) -> list[tuple]:
    return [(m.joint(j).name, int(m.jnt_type[j]), tuple(m.jnt_axis[j]), tuple(m.jnt_range[j]),
             m.body(m.jnt_bodyid[j]).name) for j in range(m.njnt)]


@pytest.mark.parametrize(("nominal", "real"), PAIRS)
def test_the_real_arm_is_the_nominal_one_joint_for_joint(nominal, real):
    nom, rea = _model(nominal), _model(real)
    assert _joints(rea) == _joints(nom)
    assert (rea.nq, rea.nv, rea.nu) == (nom.nq, nom.nv, nom.nu)
    assert list(rea.actuator_trnid[:, 0]) == list(nom.actuator_trnid[:, 0])
    assert rea.opt.timestep == nom.opt.timestep and rea.opt.integrator == nom.opt.integrator
    np.testing.assert_array_equal(rea.opt.gravity, nom.opt.gravity)
    assert rea.opt.disableflags == nom.opt.disableflags
    for i in range(1, nom.nbody):  # every nominal body is there, unchanged
        b = rea.body(nom.body(i).name)
        assert rea.body(b.parentid[0]).name == nom.body(nom.body_parentid[i]).name
        for field in ("pos", "quat", "ipos", "iquat", "mass", "inertia"):
            np.testing.assert_array_equal(getattr(b, field), getattr(nom.body(i), field),
                                          err_msg=f"{real}: {b.name}.{field}")


@pytest.mark.parametrize(("nominal", "real"), PAIRS)
def test_every_joint_has_damping_and_coulomb_friction(nominal, real):
    nom, rea = _model(nominal), _model(real)
    assert np.all(nom.dof_damping == 0) and np.all(nom.dof_frictionloss == 0)
    assert np.all(rea.dof_damping > 0) and np.all(rea.dof_frictionloss > 0)


def test_arm7_real_has_another_armature_on_every_joint():
    nom, rea = _model("arm7.xml"), _model("arm7_real.xml")
    assert np.all(rea.dof_armature != nom.dof_armature)
    assert np.all(rea.dof_armature > 0)


def test_the_payload_is_a_tenth_of_the_arm_on_its_last_link():
    nom, rea = _model("arm7.xml"), _model("arm7_real.xml")
    assert rea.nbody == nom.nbody + 1
    p = rea.body("payload")
    assert rea.body_jntnum[p.id] == 0  # welded: no joint
    last = rea.jnt_bodyid[rea.njnt - 1]
    assert p.parentid[0] == last and rea.body(last).name == "flange"
    arm = nom.body_mass[1:].sum()  # every link moves (the first one yaws)
    assert 0.05 <= p.mass[0] / arm <= 0.15
    assert np.all(p.inertia > 1e-6)  # a body, not a point
    # its centre sits off the flange, along the tool axis (-z) and off it
    d = mujoco.MjData(rea)
    mujoco.mj_forward(rea, d)
    R = d.xmat[last].reshape(3, 3)
    c = R.T @ (d.xipos[p.id] - d.xpos[last])  # in the flange's frame
    assert c[2] < -0.02 and np.hypot(c[0], c[1]) > 0.01


def test_two_link_real_keeps_its_base_parameters():
    """Inertias unchanged and no armature on hinge b: the adaptive twin's truth is the
    paper arm's."""
    rea, nom = (true_parameters(load_scenario("hard", {"robot.mjcf": f}).config)
                for f in ("two_link_real.xml", "two_link_arm.xml"))
    np.testing.assert_array_equal(rea, nom)


def _rms_error(preset: str, over: dict) -> np.ndarray:
    """Per-joint RMS of q_ref - q over t >= 2 s of a 4 s remote run (after the start-up,
    where q0 is off the reference), and that it stayed finite."""
    r = simulate_remote(load_scenario(preset, {"sim.T": 4.0, **over}).config)
    assert np.isfinite(r.q).all() and np.isfinite(r.qd).all()
    e = (r.q_ref - r.q)[r.t >= 2.0]
    return np.sqrt((e ** 2).mean(axis=0))


def test_arm7_real_tracks_under_the_proposed_gains():
    rms = _rms_error("arm7_hard", {"robot.mjcf": "arm7_real.xml", "controller.kp": ARM7_REAL_KP,
                                   "controller.kd": ARM7_REAL_KD})
    # measured 0.00196 0.0792 0.0301 0.0663 0.00534 0.0260 0.00364 rad (the nominal arm7.xml
    # under arm7_hard's gains: 0.00009 0.0856 0.0253 0.0614 0.00082 0.0198 0.00209)
    measured = np.array([0.00196, 0.0792, 0.0301, 0.0663, 0.00534, 0.0260, 0.00364])
    assert np.all(rms < 1.5 * measured), rms
    # arm7_hard's gains let the payload sag the wrist (measured 0.0972 rad on wrist_pitch)
    sag = _rms_error("arm7_hard", {"robot.mjcf": "arm7_real.xml"})
    assert sag[5] > 2.0 * rms[5]


def test_two_link_real_tracks_under_the_papers_gains():
    rms = _rms_error("hard", {"robot.mjcf": "two_link_real.xml"})
    # measured 0.0335 0.0237 rad (two_link_arm.xml: 0.0286 0.0215), kp 30, kd 10
    assert np.all(rms < 1.5 * np.array([0.0335, 0.0237])), rms
