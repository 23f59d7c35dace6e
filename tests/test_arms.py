"""Any arm: n-DOF remote and local methods on MuJoCo-computed dynamics."""

import json

import mujoco
import numpy as np
import pytest

from telerecon import rrread
from telerecon.config import load_scenario
from telerecon.engine import run_scenario
from telerecon.robot import compile_model, load_spec, scale_masses
from telerecon.robot.nominal import build_nominal

METHODS = ["proposed", "no_torque", "hgp", "cascade", "twin"]


@pytest.fixture(scope="module")
def default_runs():
    """``run_scenario(preset, sim.T = 8)`` once per preset, for every test of this module
    that reads that run (the default evaluation: ``minimal`` on the bundled arms)."""
    runs = {}

    def run(preset):
        if preset not in runs:
            runs[preset] = run_scenario(load_scenario(preset, {"sim.T": 8.0}))[0]
        return runs[preset]

    return run


@pytest.mark.parametrize(("preset", "n"), [("arm3_ideal", 3), ("arm7_hard", 7)])
def test_every_method_runs_on_the_arm(default_runs, preset, n):
    res = default_runs(preset)
    assert res.remote.q.shape == (8000, n) and res.config.nominal.backend == "mujoco"
    assert set(METHODS) <= set(res.metrics)
    assert len(res.metrics["smdo"]["tau_rel_rmse"]) == n
    assert res.local.x1["twin"].shape == (8000, n)
    assert not res.metrics["twin"]["diverged"] and res.metrics["twin"]["peak_q_err"] < 0.05
    # every joint moves
    assert np.all(np.ptp(res.remote.q, axis=0) > 0.05)


def test_three_link_without_gravity_all_paper_methods_converge():
    paper = ["proposed", "no_torque", "hgp"]  # only these run: the others are not checked
    res = run_scenario(load_scenario("arm3_ideal", {"sim.T": 20.0, "local.methods": paper}))[0]
    for m in paper:
        assert not res.metrics[m]["diverged"], m


def test_mass_scale_through_mjspec():
    spec = load_spec("arm7.xml")
    base = spec.compile()
    scaled = scale_masses(load_spec("arm7.xml"), 0.8, {"forearm": 0.5}).compile()
    i = base.body("forearm").id
    np.testing.assert_allclose(scaled.body_mass[1:i], 0.8 * base.body_mass[1:i])
    np.testing.assert_allclose(scaled.body_mass[i], 0.4 * base.body_mass[i])
    np.testing.assert_allclose(scaled.body_inertia[i], 0.4 * base.body_inertia[i])
    with pytest.raises(ValueError, match="names no body 'nope'"):
        scale_masses(load_spec("arm7.xml"), 1.0, {"nope": 2.0})


def test_each_spec_is_the_callers_own_and_an_edited_file_is_read_again(tmp_path):
    """load_spec parses a file once (per size and modification time) and hands out copies:
    one changed is no other, and a file written again is parsed again."""
    import os
    import shutil

    from telerecon.robot.mjcf import resolve_mjcf

    path = tmp_path / "arm.xml"
    shutil.copy(resolve_mjcf("two_link_arm.xml"), path)
    a = load_spec(str(path))
    a.body("link_a").mass = 7.0
    b = load_spec(str(path))
    assert b.body("link_a").mass == 1.0 and a.body("link_a").mass == 7.0
    path.write_text(path.read_text().replace('mass="1"', 'mass="2"', 1))
    os.utime(path, ns=(1, 1))  # another modification time, whatever the clock's grain
    assert load_spec(str(path)).body("link_a").mass == 2.0


def test_nominal_model_is_the_perturbed_arm():
    cfg = load_scenario("arm7_hard").config
    nominal = build_nominal(cfg)
    plant = compile_model(load_spec("arm7.xml"), 9.81, 0.001)
    assert nominal.model.body_mass.sum() == pytest.approx(0.8 * plant.body_mass.sum())
    assert nominal.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_LIMIT


def test_a_users_mjcf_with_a_slide_joint(cli, tmp_path):
    xml = tmp_path / "slider.xml"
    xml.write_text("""<mujoco><option timestep="0.001" integrator="RK4"/>
      <worldbody><body name="cart"><joint name="x" type="slide" axis="1 0 0"/>
        <inertial pos="0 0 0" mass="2" diaginertia="0.01 0.01 0.01"/>
        <body name="pole"><joint name="th" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 -0.3" mass="0.5" diaginertia="0.004 0.004 0.0001"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.6" size="0.02" mass="0"/>
        </body></body></worldbody>
      <actuator><motor joint="x"/><motor joint="th"/></actuator></mujoco>""")
    toml = tmp_path / "slider.toml"
    toml.write_text(f"""[scenario]\nname = "slider"\n[sim]\nT = 6.0\ngravity = 9.81
q0 = [0.0, 0.2]\nqd0 = [0.0, 0.0]\n[robot]\nmjcf = "{xml}"\n[controller]\nkp = [50.0, 20.0]
kd = [10.0, 3.0]\n[reference]\nkind = "sines"\noffset = [0.0, 0.0]\namplitude = [0.3, 0.4]
omega = [0.5, 0.4]\nphase = [0.0, 0.0]\n[smdo]\nlambda1 = 10.0\nlambda2 = 10.0
lambda3 = 300.0\nlambda4 = 50.0\n[channel]\ndelay = 0.5\n[nominal]\nbackend = "mujoco"
mass_scale = 0.9\n[local]\nmethods = ["twin", "proposed"]\n""")
    out = tmp_path / "slider.rrd"
    p = cli("run", str(toml), "--json", "--save", str(out))
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert not data["metrics"]["twin"]["diverged"]
    ents = rrread.entity_paths(out)
    assert "/remote/q/x" in ents and "/remote/q/th" in ents


def test_arm_drawn_from_mujoco_body_poses(cli, tmp_path):
    out = tmp_path / "arm7.rrd"
    p = cli("run", "arm7_hard", "--set", "sim.T=3", "--set", "log.every=50", "--set",
            "local.methods=twin", "--json", "--save", str(out))
    assert p.returncode == 0, p.stderr
    model = compile_model(load_spec("arm7.xml"), 9.81, 0.001)
    data = mujoco.MjData(model)
    joints = [model.joint(j).name for j in range(model.njnt)]
    cols = [rrread.read_scalars(out, f"remote/q/{jn}")[1][:, 0] for jn in joints]
    q = np.stack(cols, axis=1)
    strips = rrread.read_strips(out, "world/true")
    assert len(strips) == len(q)
    for i in (0, len(q) // 2, len(q) - 1):
        data.qpos[:] = q[i]
        mujoco.mj_kinematics(model, data)
        pts = strips[i][1]
        assert pts.shape == (8, 3)  # seven bodies and the tip
        np.testing.assert_allclose(pts[:7], data.xpos[1:], atol=1e-6)
        np.testing.assert_allclose(pts[7], data.site_xpos[0], atol=1e-6)


@pytest.mark.parametrize(("args", "message"), [
    (["arm7_hard", "--set", "controller.kp=[1, 2]"], "controller.kp has 2 values for 7 joints"),
    (["arm7_hard", "--set", "nominal.backend=analytic"], "needs nominal.backend = 'mujoco'"),
    (["arm7_hard", "--set", "nominal.m_a=2"], "use nominal.mass_scale"),
    (["arm7_hard", "--set", "sim.q0=[0.1, 0.1]", "--set", "sim.qd0=[0, 0]"],
     "reference.offset, amplitude, omega and phase need one entry per joint"),
    (["compare", "--set", "robot.mjcf=arm7.xml", "--set", "nominal.backend=mujoco"],
     "sim.q0 and sim.qd0 have 2 entries; arm7.xml has 7 joints"),
    (["compare", "--set", "robot.mjcf=arm3.xml", "--set", "nominal.backend=mujoco",
      "--set", "sim.q0=[0,0,0]", "--set", "sim.qd0=[0,0,0]"], "the reference commands 2 joints"),
])
def test_arm_mismatches_are_one_line_errors(cli, args, message):
    p = cli("run", *args, "--headless")
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and message in p.stderr


# ------------------------------------------- the minimal MuJoCo evaluation (issue #17)


@pytest.mark.parametrize("preset", ["arm3_ideal", "arm7_hard"])
def test_minimal_evaluation_gives_mj_forwards_numbers(default_runs, preset, monkeypatch):
    """The preset, every method and the SMDO, on the minimal stages and on mj_forward.

    On 8 s of the preset's 60 (4 and 8 delays, every method long past its start-up
    after d, and the metrics' settled part [2d, T] seen): the two evaluations must
    agree at every step, which a short run shows as well as the whole (the first 20 s
    took 4.5 s each where 8 s take 1; the whole took 9 s).  The minimal run is the
    default one, shared with test_every_method_runs_on_the_arm."""
    from telerecon.robot import nominal

    cfg = load_scenario(preset, {"sim.T": 8.0}).config
    assert build_nominal(cfg).evaluation == "minimal"  # the default on the bundled arms
    runs = {"minimal": default_runs(preset)}
    monkeypatch.setattr(nominal, "EVALUATION", "forward")
    assert build_nominal(cfg).evaluation == "forward"
    runs["forward"] = run_scenario(load_scenario(preset, {"sim.T": 8.0}))[0]
    assert runs["forward"].config == runs["minimal"].config == cfg
    old, new = runs["forward"], runs["minimal"]
    assert set(old.local.x1) == set(new.local.x1) == set(cfg.local.methods)
    for m in cfg.local.methods:
        for a, b in ((old.local.x1[m], new.local.x1[m]), (old.local.x2[m], new.local.x2[m])):
            assert np.isfinite(a).all() and np.abs(a - b).max() <= 1e-12, m
        for key, v in old.metrics[m].items():
            if isinstance(v, float) and np.isfinite(v):
                assert abs(new.metrics[m][key] - v) <= 1e-12 * max(1.0, abs(v)), (m, key)
            else:
                assert new.metrics[m][key] == v, (m, key)
    for key in ("tau_hat", "eta_hat", "q", "qd"):
        assert np.abs(getattr(old.remote, key) - getattr(new.remote, key)).max() <= 1e-12, key


def _arm7(edit=None, limits_off=True) -> mujoco.MjModel:
    spec = load_spec("arm7.xml")
    if edit is not None:
        edit(spec)
    model = compile_model(spec, 9.81, 0.001)
    if limits_off:
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return model


def _damped(spec):
    for j in spec.joints:  # MuJoCo 4: (linear, and two nonlinear coefficients)
        j.damping = [0.3, 0.0, 0.0]
        j.stiffness = [2.0, 0.0, 0.0]


@pytest.mark.parametrize("edit", [None, _damped], ids=["arm7", "arm7_damped_sprung"])
def test_minimal_accel_and_mass_match_mj_forward_at_random_states(edit, rng):
    """qacc and M from the minimal stages against a fresh mj_forward, passive forces included."""
    from telerecon.robot.dynamics import MujocoModel

    model = _arm7(edit)
    fast, full = MujocoModel(model, "minimal"), MujocoModel(model, "forward")
    n = model.nv
    q, qd, u = (rng.uniform(-2, 2, (200, n)) for _ in range(3))
    acc = fast.accel_batch(q, qd, u)
    assert np.array_equal(acc, full.accel_batch(q, qd, u))
    d = mujoco.MjData(model)
    for i in range(len(q)):  # and against the bindings' own mj_forward
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q[i], qd[i], u[i]
        mujoco.mj_forward(model, d)
        assert np.array_equal(acc[i], d.qacc)
    assert np.array_equal(fast.mass_matrix_batch(q), full.mass_matrix_batch(q))
    if edit is not None:  # the passive forces are in it: without them qacc would differ
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q[0], qd[0], u[0]
        mujoco.mj_forward(model, d)
        assert np.abs(d.qfrc_passive).max() > 0.1


def _position_actuators(spec):
    for a in spec.actuators:
        a.set_to_position(kp=10.0)


def _contacts(spec):
    spec.option.disableflags = 0  # the MJCF disables contacts; and geoms that can touch
    for g in spec.geoms:
        g.contype, g.conaffinity = 1, 1


@pytest.mark.parametrize(("edit", "limits_off", "blocker"), [
    (None, False, "joint limits"),
    (_contacts, True, "contacts"),
    (_position_actuators, True, "actuators"),
])
def test_models_the_minimal_stages_do_not_cover_keep_mj_forward(edit, limits_off, blocker):
    from telerecon.robot.dynamics import MujocoModel, minimal_blocker

    model = _arm7(edit, limits_off)
    assert blocker in minimal_blocker(model)
    assert MujocoModel(model).evaluation == "forward"
    with pytest.raises(ValueError, match="minimal evaluation needs a model without"):
        MujocoModel(model, "minimal")
    assert minimal_blocker(_arm7()) is None
