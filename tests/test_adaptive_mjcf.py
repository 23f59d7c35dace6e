"""The adaptive twin on MJCF arms: the regressor against MuJoCo, identification, the guard,
no leak, and identification off is the twin."""


import mujoco
import numpy as np
import pytest
from conftest import assert_observe_chunking_invariant

from telerecon.cache import remote_key
from telerecon.config import apply_overrides, load_scenario
from telerecon.engine import chunk_sizes, observe, simulate_remote
from telerecon.local.pipeline import LocalPipeline
from telerecon.robot.mjcf import compile_model, load_spec
from telerecon.robot.mjregressor import (
    NB,
    MjcfParameters,
    bodies_fields,
    body_fields,
    body_vector,
    consistent,
)
from tests.test_beyond import _perturbed


def _model(name):
    m = mujoco.MjModel.from_xml_path(f"assets/{name}.xml")
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return m


def _mass(p, q):
    d = mujoco.MjData(p.model)
    d.qpos[:] = q
    mujoco.mj_forward(p.model, d)
    M = np.zeros((p.nv, p.nv))
    mujoco.mj_fullM(p.model, d, M)
    return M


@pytest.mark.parametrize("name", ["arm3", "arm7"])
def test_momentum_and_the_rest_of_the_torque_are_linear_in_the_parameters(name):
    """P pi = M(q) qd (mj_fullM) and W pi = qfrc_bias - Mdot qd (MuJoCo's bias, Mdot by a
    central difference along qd), at random states, with gravity."""
    p = MjcfParameters(_model(name))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v = rng.uniform(-1.5, 1.5, p.nv), rng.uniform(-2, 2, p.nv)
        P, W = p.rows(q, v)
        M = _mass(p, q)
        np.testing.assert_allclose(P @ p.nominal, M @ v, rtol=0, atol=1e-13 * np.abs(M @ v).max())
        d = mujoco.MjData(p.model)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(p.model, d)
        h = 1e-6
        Mdot = (_mass(p, q + h * v) - _mass(p, q - h * v)) / (2 * h)
        ref = d.qfrc_bias - Mdot @ v
        np.testing.assert_allclose(W @ p.nominal, ref, rtol=0, atol=1e-8 * np.abs(ref).max())
        assert np.abs(ref).max() > 0.1  # gravity and motion: the check is not trivially 0
        # the bindings' path (where MuJoCo's library cannot be found) gives the same rows
        stages, p.stages = p.stages, None
        try:
            P2, W2 = p.rows(q, v)
        finally:
            p.stages = stages
        np.testing.assert_array_equal(P2, P)
        np.testing.assert_array_equal(W2, W)


def test_fields_and_parameters_are_one_map_and_its_inverse():
    p = MjcfParameters(_model("arm7"))
    m = p.model
    for b in p.bodies:
        v = body_vector(m.body_mass[b], m.body_ipos[b], m.body_iquat[b], m.body_inertia[b])
        # a body turned and shifted: the inverse gives its fields, the map gives it back
        v2 = v * 1.3 + np.r_[0, 0.01, -0.02, 0.005, 0.002, 0.001, 0.003, 1e-4, -2e-4, 5e-5] * v[0]
        assert consistent(v2, 0, 1e-6)
        mass, ipos, iquat, inertia = body_fields(v2)
        np.testing.assert_allclose(body_vector(mass, ipos, iquat, inertia), v2, rtol=1e-12,
                                   atol=1e-15)
    bad = p.nominal[:NB].copy()
    bad[4:7] = [1e-4, 1e-4, 1.0]  # breaks the triangle inequality of the principal moments
    assert not consistent(bad, 0, 1e-6)
    bad = p.nominal[:NB].copy()
    bad[0] = -bad[0]
    assert not consistent(bad, 0, 1e-6)


def _one_body_fields(p):
    """body_fields as it was written for one body (each array its own, one LAPACK call
    each): the reference the stacked bodies_fields must equal bit for bit."""
    m = float(p[0])
    c = p[1:4] / m
    Io = np.array([[p[4], p[7], p[8]], [p[7], p[5], p[9]], [p[8], p[9], p[6]]])
    Ic = Io - m * (c @ c * np.eye(3) - np.outer(c, c))
    w, V = np.linalg.eigh(Ic)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, V.ravel())
    return m, c, quat, w


def test_the_bodies_fields_in_one_call_are_each_bodys_own_to_the_bit():
    p = MjcfParameters(_model("arm7"))
    m = p.model
    rng = np.random.default_rng(5)
    # the nominal bodies, and each of them scaled, shifted and turned at random (a turn
    # whose eigenvectors come out a mirror image: det V < 0 is taken both ways)
    P = [p.nominal[:NB * len(p.bodies)].reshape(-1, NB)]
    for b in rng.choice(p.bodies, 60):
        quat = rng.normal(size=4)
        P.append(body_vector(m.body_mass[b] * rng.uniform(0.5, 2.0),
                             m.body_ipos[b] + rng.normal(0, 0.02, 3), quat / np.linalg.norm(quat),
                             m.body_inertia[b] * rng.uniform(0.5, 2.0)))
    P = np.vstack(P)
    assert all(consistent(v, 0, 1e-9) for v in P)
    mass, ipos, iquat, inertia = bodies_fields(P)
    for i, v in enumerate(P):
        m, c, quat, w = _one_body_fields(v)
        assert mass[i] == m
        for got, want in ((ipos[i], c), (iquat[i], quat), (inertia[i], w)):
            assert got.tobytes() == want.tobytes()


def _run(cfg, remote, chunk=None):
    lp = LocalPipeline(cfg)
    done = 0
    for n in chunk_sizes(cfg.steps, chunk):
        lp.step(remote.slice(slice(done, done + n)))
        done += n
    return lp.observers["adaptive"]


def _truth(cfg):
    """The parameters of the arm the remote simulates."""
    return MjcfParameters(compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt))


ARM3 = {"sim.T": 30.0, "sim.gravity": 9.81, "disturbance.amplitude": 0.0,
        "nominal.mass_scale": 0.8, "nominal.body_mass_scale": {"link2": 1.4},
        "local.methods": ["adaptive"], "local.assumed_kp": [45.0, 50.0, 14.0],
        "local.adaptive_forgetting": 1.0,
        # a reference that excites the inertias (and the armatures) as well as gravity
        "reference.omega": [1.1, 1.7, 2.3], "reference.phase": [0.0, 1.0, 2.0]}


@pytest.fixture(scope="module")
def arm3_noise_free():
    """The remote of ARM3 (30 s), simulated once for every test that reads it."""
    cfg = load_scenario("arm3_ideal", ARM3).config
    return simulate_remote(cfg)


#: the scales, armatures and stiffnesses have settled by 10 s: their largest error was
#: 1.76e-3 on 10, 15, 20 and 30 s of the constant link (bound 2e-3), and on the packet
#: links below 2.6 % and 1.4 % on 10 s against 2.3 % and 1.3 % on 30 s (bound 5 %)
SCALES_T = 10.0


def _arm3_first(cfg, remote):
    """The first sim.T of ARM3's remote: the same plant run (the keys that differ are local)."""
    assert remote_key(apply_overrides(cfg, {"sim.T": ARM3["sim.T"]})) == remote_key(
        load_scenario("arm3_ideal", ARM3).config)
    return remote.slice(slice(0, cfg.steps))


def test_identification_recovers_a_three_link_arm_and_its_gains_from_noise_free_data(
        arm3_noise_free):
    """arm3 with gravity, no disturbance, masses believed 0.8 and (link2) 1.12 of the truth,
    kp believed wrong on every joint: the scales, armatures and stiffnesses come out."""
    cfg = load_scenario("arm3_ideal", {**ARM3, "sim.T": SCALES_T}).config
    ad = _run(cfg, _arm3_first(cfg, arm3_noise_free))
    p = ad.ident.params
    truth = _truth(cfg).nominal
    nb = len(p.bodies)
    true_scale = truth[0:NB * nb:NB] / p.nominal[0:NB * nb:NB]
    want = np.r_[true_scale, truth[NB * nb:], cfg.controller.kp]
    assert np.abs(ad.nominal / want - 1).max() > 0.2  # it starts far off
    np.testing.assert_allclose(ad.used, want, rtol=2e-3)
    assert ad.excited.all()


def test_inertial_parameters_predict_the_true_torque_from_noise_free_data(arm3_noise_free):
    """With all ten parameters per body only the combinations that move the arm are
    identifiable: the estimate's momentum and torque match the true arm's, and so do the
    model in use's, a rigid arm's (on this planar arm the axes that never turn stay at
    their nominal inertia, which breaks the triangle inequality of the RLS estimate; its
    projection onto the rigid arms moves them instead, docs/BEYOND.md).  When written:
    1.0e-4 (the RLS estimate) and 1.4e-4 (the model in use) of the torque's size; 0.5
    for the model in use when the bisection stopped it at the edge."""
    cfg = load_scenario("arm3_ideal", {**ARM3, "local.adaptive_parameters": "inertial",
                                       "local.assumed_kp": []}).config
    assert remote_key(cfg) == remote_key(load_scenario("arm3_ideal", ARM3).config)
    ad = _run(cfg, arm3_noise_free)  # local keys only: the same plant run
    truth = _truth(cfg)
    p = ad.ident.params
    raw = (ad.ident.theta * ad.ident.scale)[:p.npi]
    rng = np.random.default_rng(5)
    used = p.vector()
    worst, used_worst, nominal_worst = 0.0, 0.0, 0.0
    for _ in range(20):
        q, v = rng.uniform(-0.5, 0.8, p.nv), rng.uniform(-1, 1, p.nv)
        P, W = truth.rows(q, v)
        ref = np.r_[P @ truth.nominal, W @ truth.nominal]
        size = np.abs(ref).max()
        worst = max(worst, np.abs(np.r_[P @ raw, W @ raw] - ref).max() / size)
        used_worst = max(used_worst, np.abs(np.r_[P @ used, W @ used] - ref).max() / size)
        nominal_worst = max(nominal_worst,
                            np.abs(np.r_[P @ p.nominal, W @ p.nominal] - ref).max() / size)
    assert nominal_worst > 0.05
    assert worst < 1e-3
    assert used_worst < 1e-3
    assert all(consistent(used, NB * b, 1e-6) for b in range(len(p.bodies)))


def test_guard_holds_without_excitation_on_a_mujoco_arm():
    """A constant reference on arm7 with gravity: the arm only sags to where its PD holds
    it, the model in use stays a rigid arm's at every chunk and, once settled, predicts no
    worse than the twin.  On 8 s (eight chunks checked; the second half's ISE 0.37 of the
    twin's, 0.45 on 12 s)."""
    q0 = [0.0, 0.3, 0.0, 0.6, 0.0, 0.2, 0.0]
    cfg = load_scenario("arm7_hard", {"sim.T": 8.0, "reference.amplitude": [0.0] * 7,
                                      "sim.q0": q0, "reference.offset": q0,
                                      "local.methods": ["twin", "adaptive"]}).config
    remote = simulate_remote(cfg)
    lp = LocalPipeline(cfg)
    ad = lp.observers["adaptive"]
    p = ad.ident.params
    x1 = {"twin": [], "adaptive": []}
    for k in range(0, cfg.steps, 1000):
        out = lp.step(remote.slice(slice(k, k + 1000)))
        for m in x1:
            x1[m].append(out.x1[m])
        pi = p.vector()
        assert all(consistent(pi, NB * b, 1e-6) for b in range(len(p.bodies)))
        assert np.all(p.model.dof_armature >= 0) and np.all(ad.twin.gains[-2] > 0)
    k = cfg.steps // 2  # once its first estimates have settled, as on the two-link arm
    ise = {m: np.sum((remote.q[k:] - np.concatenate(v)[k:]) ** 2) for m, v in x1.items()}
    assert ise["adaptive"] <= ise["twin"]


@pytest.fixture(scope="module")
def arm3_short():
    cfg = load_scenario("arm3_ideal", {"sim.T": 6.0, "sim.gravity": 9.81,
                                       "nominal.mass_scale": 0.8, "disturbance.amplitude": 0.02,
                                       "local.methods": ["twin", "adaptive"]}).config
    return cfg, simulate_remote(cfg)


@pytest.fixture(scope="module")
def arm3_short_observed(arm3_short):
    """``arm3_short`` observed in one chunk, for the two tests below that compare with it."""
    cfg, remote = arm3_short
    return observe(cfg, remote)


def test_adaptive_on_mujoco_with_identification_off_is_the_twin_bit_for_bit(
        arm3_short, arm3_short_observed):
    cfg, remote = arm3_short
    off = observe(apply_overrides(cfg, {"local.adaptive_gain": 0.0}), remote)
    np.testing.assert_array_equal(off.x1["adaptive"], off.x1["twin"])
    np.testing.assert_array_equal(off.x2["adaptive"], off.x2["twin"])
    on = arm3_short_observed
    assert np.abs(on.x1["adaptive"] - off.x1["twin"]).max() > 1e-4


def test_adaptive_on_mujoco_does_not_depend_on_the_chunking_and_does_not_leak(
        arm3_short, arm3_short_observed):
    cfg, remote = arm3_short
    a = arm3_short_observed
    b = observe(cfg, remote, chunk=777)
    np.testing.assert_array_equal(a.x1["adaptive"], b.x1["adaptive"])
    np.testing.assert_array_equal(a.x2["adaptive"], b.x2["adaptive"])
    k0, D = 3000, cfg.delay_steps
    c = observe(cfg, _perturbed(remote, k0), chunk=333)
    np.testing.assert_array_equal(a.x1["adaptive"][:k0 + D + 1], c.x1["adaptive"][:k0 + D + 1])
    np.testing.assert_array_equal(a.x2["adaptive"][:k0 + D + 1], c.x2["adaptive"][:k0 + D + 1])
    assert np.abs(a.x1["adaptive"][k0 + D + 2:] - c.x1["adaptive"][k0 + D + 2:]).max() > 1e-6


@pytest.fixture(scope="module")
def arm7_hard():
    """arm7_hard's remote on 8 s, for both tests that compare adaptive with the twin there
    (its first 6 s are the remote of the 6 s run: the link's keys are local).  Adaptive's
    error over [2d, T] is 0.022 of the twin's on 8 s, 0.017 on 12 s (bound 0.1)."""
    cfg = load_scenario("arm7_hard", {"sim.T": 8.0,
                                      "local.methods": ["twin", "adaptive"]}).config
    return cfg, simulate_remote(cfg)


def test_adaptive_beats_the_twin_on_arm7_hard(arm7_hard):
    cfg, remote = arm7_hard
    out = observe(cfg, remote)
    k = 2 * cfg.delay_steps
    err = {m: np.sum((remote.q[k:] - out.x1[m][k:]) ** 2) for m in out.x1}
    assert err["adaptive"] < 0.1 * err["twin"]


def test_a_bad_parameter_kind_is_a_one_line_error(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = cli("run", "arm3_ideal", "--headless", "--set", "local.methods=adaptive",
            "--set", "local.adaptive_parameters=masses")
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("telerecon: error: ")
    assert "local.adaptive_parameters" in lines[0] and "scale" in lines[0]
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------
# on packet links: each sample once, at its own time stamp (tests/test_adaptive.py)

JITTERY = {"channel.rate": 100, "channel.jitter": 0.05}




@pytest.mark.parametrize("link", [JITTERY, {"channel.rate": 50}], ids=["100Hz-jitter", "50Hz"])
def test_identification_recovers_a_three_link_arm_over_a_packet_link(arm3_noise_free, link):
    """The noise-free arm3 run of the constant link (0.18 % when written) over a 100 Hz
    link that reorders and a 50 Hz one: 2.3 % and 1.3 % when written (the trapezoid of the
    gravity and Coriolis terms over 10-80 ms; 2.6 % and 1.4 % on SCALES_T, which this
    runs).  With each held or skipped sample taken for one step, 580 % and 420 %; with
    the gaps' torque linear between their ends, 27 % and 200 %."""
    cfg = load_scenario("arm3_ideal", {**ARM3, **link, "sim.T": SCALES_T}).config
    ad = _run(cfg, _arm3_first(cfg, arm3_noise_free))
    p = ad.ident.params
    truth = _truth(cfg).nominal
    nb = len(p.bodies)
    want = np.r_[truth[0:NB * nb:NB] / p.nominal[0:NB * nb:NB], truth[NB * nb:],
                 cfg.controller.kp]
    np.testing.assert_allclose(ad.used, want, rtol=5e-2)


@pytest.mark.parametrize("chunk", [777, 1])
def test_adaptive_on_mujoco_over_a_packet_link_does_not_depend_on_the_chunking(arm3_short,
                                                                             chunk):
    cfg, remote = arm3_short
    cfg = apply_overrides(cfg, {**JITTERY, "channel.duplicate": 0.1, "channel.loss": 0.05,
                                "sim.T": 6.0 if chunk > 1 else 1.5})
    assert_observe_chunking_invariant(cfg, remote.slice(slice(0, cfg.steps)), chunk, "adaptive")


def test_adaptive_beats_the_twin_on_arm7_over_a_jittery_100hz_link(arm7_hard):
    """ISE 0.0239 against the twin's 0.0028 before each sample entered at its own time
    stamp; 0.0005 when written."""
    cfg = load_scenario("arm7_hard", {"sim.T": 6.0, "channel.delay": 1.0, **JITTERY,
                                      "local.methods": ["twin", "adaptive"]}).config
    base, whole = arm7_hard
    assert remote_key(apply_overrides(cfg, {"sim.T": base.sim.T})) == remote_key(base)
    remote = whole.slice(slice(0, cfg.steps))
    out = observe(cfg, remote)
    ise = {m: np.sum((remote.q - out.x1[m]) ** 2) * cfg.sim.dt for m in out.x1}
    assert ise["adaptive"] < 0.5 * ise["twin"]
