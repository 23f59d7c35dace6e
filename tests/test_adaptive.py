"""The local side's belief about the remote (local.assumed_kp/kd) and the adaptive twin."""

import numpy as np
import pytest
from conftest import assert_observe_chunking_invariant

from telerecon.config import apply_overrides, load_scenario
from telerecon.engine import observe, simulate_remote
from telerecon.local.adaptive import ANCHOR_RATE, GATE_MARGIN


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


def test_keys_lists_the_beliefs(cli):
    ran = cli("keys")
    assert ran.returncode == 0, ran.stderr
    out = ran.stdout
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
def test_bad_beliefs_are_one_line_errors(value, says, cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for key in ("local.assumed_kp", "local.assumed_kd"):
        p = cli("run", "hard", "--headless", "--set", f"{key}={value}")
        assert p.returncode == 2
        assert p.stdout == ""
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("telerecon: error: ") and says in lines[0]
        assert key in lines[0]
        assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------
# the regressor of the analytic arm


def test_regressor_is_the_analytic_model():
    from telerecon.robot.dynamics import TwoLinkModel
    from telerecon.robot.regressor import (
        TwoLinkBaseModel,
        base_parameters,
        momentum_regressor,
        regressor,
    )

    rng = np.random.default_rng(3)
    model = TwoLinkModel(1.3, 0.4, 0.55, 0.45, 9.81)
    pi = base_parameters(*model.params)
    base = TwoLinkBaseModel(pi)
    for _ in range(20):
        q, qd, u = rng.normal(size=(3, 2))
        qdd = model.accel(q, qd, u)
        # Y pi = M qdd + C qd + G
        np.testing.assert_allclose(regressor(q, qd, qdd) @ pi, u, rtol=0, atol=1e-12)
        # the same arm in base parameters: bit for bit
        np.testing.assert_array_equal(base.accel(q, qd, u), qdd)
        np.testing.assert_array_equal(base.mass_matrix(q), model.mass_matrix(q))
        # tau = d/dt (P pi) + W pi, the derivative along the motion by central differences
        P, W = momentum_regressor(q, qd)
        np.testing.assert_allclose(P @ pi, model.mass_matrix(q) @ qd, atol=1e-14)
        h = 1e-6
        Pp, _ = momentum_regressor(q + h * qd, qd + h * qdd)
        Pm, _ = momentum_regressor(q - h * qd, qd - h * qdd)
        np.testing.assert_allclose((Pp - Pm) / (2 * h) @ pi + W @ pi, u, atol=1e-7)


# --------------------------------------------------------------------------
# the adaptive twin


def _adaptive(cfg, remote, chunk=None):
    """The adaptive observer of ``cfg`` after it has consumed the whole link."""
    from telerecon.local.pipeline import LocalPipeline

    lp = LocalPipeline(cfg)
    from telerecon.engine import chunk_sizes

    done = 0
    for n in chunk_sizes(cfg.steps, chunk):
        sub = type(remote)(**{f: getattr(remote, f)[done:done + n]
                              for f in remote.__dataclass_fields__})
        lp.step(sub)
        done += n
    return lp.observers["adaptive"]


@pytest.fixture(scope="module")
def noise_free():
    """A reference that moves both joints, no disturbance, a wrong belief about kp.  On
    10 s: the identified values have settled by then (the largest errors of the four tests
    that read this, 1.40e-3, 1.63e-3, 2.44e-3 and 2.04e-3, were the same on 10, 15 and 30 s;
    bounds 2e-3 and 3e-3)."""
    over = {"sim.T": 10.0, "disturbance.amplitude": 0.0, "reference.kind": "sines",
            "reference.offset": [0.3, 0.2], "reference.amplitude": [0.6, 0.8],
            "reference.omega": [1.1, 2.3], "reference.phase": [0.0, 1.0],
            "local.methods": ["adaptive"], "local.assumed_kp": [21.0, 39.0],
            "local.adaptive_forgetting": 1.0}
    cfg = load_scenario("hard", over).config
    return over, simulate_remote(cfg)


def test_identification_recovers_the_true_arm_and_gains_from_noise_free_data(noise_free):
    """No disturbance, a reference that moves both joints, a wrong belief about kp: the
    plant of ``noise_free`` (below), simulated once for this test and the packet links'."""
    from telerecon.robot.regressor import base_parameters

    over, remote = noise_free
    cfg = load_scenario("hard", over).config
    ad = _adaptive(cfg, remote)
    truth = np.r_[base_parameters(1.0, 0.5, 0.5, 0.5, 9.81), 30.0, 30.0]
    start = ad.nominal
    assert np.abs(start / truth - 1).min() > 0.2  # the nominal model and belief are far off
    np.testing.assert_allclose(ad.used, truth, rtol=2e-3)
    assert ad.excited.all()


def test_guard_holds_without_excitation():
    """A constant reference: the inertia is not excited and gravity is collinear with the
    stiffness; the model in use stays an arm's at every chunk and, once it has settled,
    predicts no worse."""
    from telerecon.local.pipeline import LocalPipeline
    from telerecon.robot.dynamics import TwoLinkModel
    from telerecon.robot.regressor import NPI, is_consistent

    # the arm starts where the PD holds it against gravity: it does not sag (which would
    # excite the inertia) but stays, but for the disturbance
    qr = np.array([0.4, -0.3])
    true, kp = TwoLinkModel(1.0, 0.5, 0.5, 0.5, 9.81), 30.0
    q0 = qr.copy()
    for _ in range(200):
        q0 = qr - true.bias(q0, np.zeros(2)) / kp
    cfg = load_scenario("hard", {"sim.T": 20.0, "reference.kind": "sines",
                                 "reference.offset": list(qr), "reference.amplitude": [0, 0],
                                 "reference.omega": [0, 0], "reference.phase": [0, 0],
                                 "sim.q0": list(q0),
                                 "local.methods": ["twin", "adaptive"]}).config
    assert np.all(np.asarray(cfg.controller.kp) == kp)
    remote = simulate_remote(cfg)
    lp = LocalPipeline(cfg)
    ad = lp.observers["adaptive"]
    x1 = {"twin": [], "adaptive": []}
    for k in range(0, cfg.steps, 500):
        sub = type(remote)(**{f: getattr(remote, f)[k:k + 500]
                              for f in remote.__dataclass_fields__})
        out = lp.step(sub)
        for m in x1:
            x1[m].append(out.x1[m])
        assert is_consistent(ad.model.pi, ad.nominal[:NPI])
        assert np.all(ad.twin.gains[-2] > 0)
    assert not ad.excited[0]  # the first link's inertia is not seen at rest
    # once its first estimates have settled (the second half of the run); over the first
    # seconds after d they may be a little worse or better than the nominal model (here
    # worse, up to about 3d), which is not what this checks
    k = cfg.steps // 2
    ise = {m: np.sum((remote.q[k:] - np.concatenate(v)[k:]) ** 2) for m, v in x1.items()}
    assert ise["adaptive"] <= ise["twin"]


def test_adaptive_with_identification_off_is_the_twin_bit_for_bit(hard_short):
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.methods": ["twin", "adaptive"],
                                "local.adaptive_gain": 0.0})
    out = observe(cfg, remote)
    np.testing.assert_array_equal(out.x1["adaptive"], out.x1["twin"])
    np.testing.assert_array_equal(out.x2["adaptive"], out.x2["twin"])
    # and with it on, it is not (the test can fail)
    on = observe(apply_overrides(cfg, {"local.adaptive_gain": 100.0}), remote)
    assert np.abs(on.x1["adaptive"] - out.x1["twin"]).max() > 1e-4


def test_adaptive_does_not_depend_on_the_chunking(hard_short):
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.methods": ["adaptive"]})
    a = observe(cfg, remote)
    b = observe(cfg, remote, chunk=777)
    np.testing.assert_array_equal(a.x1["adaptive"], b.x1["adaptive"])
    np.testing.assert_array_equal(a.x2["adaptive"], b.x2["adaptive"])


def test_the_twin_on_references_sliced_from_one_evaluation_is_the_same_bit_for_bit(hard_short):
    """adaptive's segments take slices of the references of the whole chunk."""
    from telerecon.local.pipeline import LocalPipeline

    cfg, remote = hard_short
    rx = LocalPipeline(cfg).receive(remote)
    a, b = (LocalPipeline(cfg).observers["twin"] for _ in range(2))
    whole = a.step(rx)
    N = len(rx["valid"])
    age = np.ascontiguousarray(rx["age"], dtype=np.int64)
    refs = b.references(N, age)
    parts = []
    for lo, hi in ((0, 1234), (1234, 1235), (1235, N)):
        seg = {k: v[lo:hi] for k, v in rx.items()}
        seg["reference"] = tuple(r[lo:hi] for r in refs)
        parts.append(b.step(seg).x1)
    np.testing.assert_array_equal(np.vstack(parts), whole.x1)
    assert np.abs(whole.x1).max() > 0.1  # it moved


def test_adaptive_beats_the_twin_on_hard(hard_short):
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.methods": ["twin", "adaptive"]})
    out = observe(cfg, remote)
    k = 3 * cfg.delay_steps  # after identification (t > 3 d)
    err = {m: np.sum((remote.q[k:] - out.x1[m][k:]) ** 2) for m in out.x1}
    assert err["adaptive"] < 0.1 * err["twin"]


@pytest.mark.parametrize(("key", "value", "says"), [
    ("local.adaptive_gain", "-1", "must be finite and non-negative"),
    ("local.adaptive_forgetting", "0", "must be in (0, 1]"),
    ("local.adaptive_forgetting", "1.5", "must be in (0, 1]"),
    ("local.adaptive_every", "0", "must be at least 1"),
    ("local.adaptive_filter", "0", "must be positive"),
])
def test_bad_adaptive_keys_are_one_line_errors(key, value, says, cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = cli("run", "hard", "--headless", "--set", "local.methods=adaptive", "--set",
            f"{key}={value}")
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("telerecon: error: ") and says in lines[0]
    assert not any(tmp_path.iterdir())


def test_reanchoring_brings_the_twin_to_the_new_model_sooner(hard_short):
    """Re-anchored on the newest sample when the model in use moves, the twin's error over
    [d, 2d] falls (it otherwise works off the nominal model's open-loop error through its
    slow correction), at most ANCHOR_RATE times per delay."""
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {"local.methods": ["adaptive"]})
    on = _adaptive(cfg, remote)
    D = cfg.delay_steps
    assert 1 <= len(on.anchors) <= ANCHOR_RATE * cfg.steps // D
    assert all(b - a >= D // ANCHOR_RATE
               for (a, _), (b, _) in zip(on.anchors, on.anchors[1:], strict=False))
    x = {r: observe(apply_overrides(cfg, {"local.adaptive_reanchor": r}), remote).x1["adaptive"]
         for r in (True, False)}
    ise = {r: np.sum((remote.q[D:2 * D] - v[D:2 * D]) ** 2) for r, v in x.items()}
    assert ise[True] < 0.9 * ise[False]  # 0.035 against 0.046 when written


# --------------------------------------------------------------------------
# the adaptive twin on packet links: each sample once, at its own time stamp

#: a 100 Hz link whose jitter reorders about half the packets: only the newest sample
#: reaches the observer, and consecutive ones are 10 to 80 ms apart
JITTERY = {"channel.rate": 100, "channel.jitter": 0.05}
#: every fault at once, on a 100 Hz link
FAULTY = {"channel.rate": 100, "channel.jitter": 0.03, "channel.loss": 0.1,
          "channel.loss_burst": 3, "channel.duplicate": 0.1, "channel.delay_amplitude": 0.2,
          "channel.delay_frequency": 1.0}


def test_adaptive_beats_the_twin_on_a_jittery_100hz_link(hard_short):
    """Before each sample entered at its own time stamp, adaptive's ISE here was 4.97
    against the twin's 0.00025 (the regression took a held sample for a static arm, and a
    sample 10-80 ms after the last for one step later); when written 0.00013."""
    from telerecon.local.pipeline import LocalPipeline

    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {**JITTERY, "local.methods": ["twin", "adaptive"]})
    lp = LocalPipeline(cfg)
    out = lp.step(remote)
    assert lp.link_stats()["reordered"] > 0.3 * lp.link_stats()["sent"]
    ise = {m: np.sum((remote.q - out.x1[m]) ** 2) * cfg.sim.dt for m in out.x1}
    assert ise["adaptive"] < 0.7 * ise["twin"]


def test_each_sample_enters_the_regression_once(hard_short):
    """Held samples, duplicates and overtaken packets: the regression has used each
    remote step that reached the observer once, the newest last."""
    from telerecon.local.pipeline import LocalPipeline

    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {**FAULTY, "local.methods": ["adaptive"]})
    lp = LocalPipeline(cfg)
    rx = lp.receive(remote)
    ad = lp.observers["adaptive"]
    ad.step(rx)
    taken = (np.arange(cfg.steps) - rx["age"])[rx["valid"]]
    assert len(taken) > 3 * len(np.unique(taken))  # most rows hold a sample already used
    assert ad.ident.count[:2].tolist() == [len(np.unique(taken)), taken.max()]
    stats = lp.link_stats()
    assert stats["duplicated"] > 0 and stats["lost"] > 0 and stats["reordered"] > 0


@pytest.mark.parametrize(("chunk", "link"), [(777, JITTERY), (777, FAULTY), (1, FAULTY)],
                         ids=["777-jittery", "777-faulty", "1-faulty"])
def test_adaptive_on_a_packet_link_does_not_depend_on_the_chunking(hard_short, link, chunk):
    """Batch, chunks of 777 steps and chunks of one step (as the live local runs it).  One
    step at a time on the faulty link only: it has the jittery link's reordering (jitter at
    100 Hz) and every other fault besides, so the jittery link in one-step chunks took the
    same paths again (0.7 s of Python steps)."""
    cfg, remote = hard_short
    cfg = apply_overrides(cfg, {**link, "local.methods": ["adaptive"],
                                "sim.T": 6.0 if chunk > 1 else 1.5})
    assert_observe_chunking_invariant(cfg, remote.slice(slice(0, cfg.steps)), chunk, "adaptive")


@pytest.mark.parametrize("link", [JITTERY, {"channel.rate": 50},
                                  {"channel.jitter": 0.03, "channel.duplicate": 0.1}],
                         ids=["100Hz-jitter", "50Hz", "jitter-duplicates"])
def test_identification_recovers_the_true_arm_over_a_packet_link(noise_free, link):
    """As on the constant link (0.14 % when written), whatever the gaps between samples:
    0.16 %, 0.14 %, 0.20 % when written.  With each held or skipped sample taken for one
    step, 34 %, 37 % and 2.7 %; with the gaps' torque linear between their ends, the
    50 Hz link gave 16 %."""
    from telerecon.robot.regressor import base_parameters

    over, remote = noise_free
    cfg = load_scenario("hard", {**over, **link}).config
    ad = _adaptive(cfg, remote)
    truth = np.r_[base_parameters(1.0, 0.5, 0.5, 0.5, 9.81), 30.0, 30.0]
    np.testing.assert_allclose(ad.used, truth, rtol=3e-3)


#: a 17-bit encoder, angle noise and the velocity from its differences through a 100 Hz
#: low-pass (the robustness matrix's sensor class), with the exact nominal two-link model
NOISY_EXACT = {"sensor.resolution": 2 * np.pi / 2**17, "sensor.q_noise": 1e-5,
               "sensor.velocity": "filtered", "sensor.velocity_cutoff": 100.0,
               "nominal.m_a": 1.0, "nominal.m_b": 0.5, "nominal.l_a": 0.5, "nominal.l_b": 0.5}


def test_the_gate_keeps_out_estimates_that_fit_the_noise():
    """With an exact nominal and noisy velocities the first updates fit the noise (kp 30 ->
    22.6 N m/rad at the first one); before the gate on the estimate's a priori error the
    twin on them reached 0.56 rad^2 per step at t = 4 s, and adaptive's ISE over 8 s was
    over 100 times the twin's.  Gated, the estimate never gets through here, and adaptive
    is the twin bit for bit."""
    cfg = load_scenario("hard", {**NOISY_EXACT, "sim.T": 8.0,
                                 "local.methods": ["twin", "adaptive"]}).config
    from telerecon.local.pipeline import LocalPipeline

    remote = simulate_remote(cfg)
    lp = LocalPipeline(cfg)
    out = lp.step(remote)
    ad = lp.observers["adaptive"]
    assert ad.ident.gate[2] > 100  # rows were tested
    # and the estimate never beat nominal
    assert GATE_MARGIN * ad.ident.gate[0] > ad.ident.gate[1]
    np.testing.assert_array_equal(out.x1["adaptive"], out.x1["twin"])


@pytest.fixture(scope="module")
def misled():
    """hard_real with perfect sensors and a clean link, the base parameters alone: the
    friction they cannot take moves the estimate, and the guard sends it back to the
    nominal model, more than once.  ``(cfg, remote, its observation in one chunk)``."""
    cfg = load_scenario("hard_real", {"sensor.resolution": 0.0, "sensor.velocity": "true",
                                      "channel.rate": 0.0, "channel.loss": 0.0,
                                      "channel.jitter": 0.0, "sim.T": 20.0,
                                      "local.adaptive_parameters": "scale",
                                      "local.methods": ["twin", "adaptive"]}).config
    remote = simulate_remote(cfg)
    return cfg, remote, observe(cfg, remote)


def test_back_at_the_nominal_model_adaptive_is_the_twin(misled):
    """Once the identification falls back to the nominal model, its twin takes the nominal
    twin's state (_sync): from the next step on adaptive gives the twin's numbers bit for
    bit until the estimate moves again.  Without it a twin a misled estimate had driven off
    stayed off on the nominal model (0.7 rad after 40 s on hard with friction)."""
    _, _, out = misled
    p = out.params["adaptive"]
    at = np.all(p == p[0], axis=1)  # params[i]: the model step i ran on
    back = np.flatnonzero(at[1:] & ~at[:-1]) + 1  # steps that fall back to nominal
    assert len(back) >= 1
    for b in back:
        end = b + np.argmax(~at[b:]) if not at[b:].all() else len(at)
        np.testing.assert_array_equal(out.x1["adaptive"][b:end], out.x1["twin"][b:end])
    assert np.any(out.x1["adaptive"][:back[0]] != out.x1["twin"][:back[0]])


def test_falling_back_does_not_depend_on_the_chunking(misled):
    cfg, remote, a = misled
    b = observe(cfg, remote, chunk=777)
    for name in ("x1", "x2", "params"):
        np.testing.assert_array_equal(getattr(a, name)["adaptive"], getattr(b, name)["adaptive"])
    p = a.params["adaptive"]
    assert np.any(p != p[0]) and np.all(p[-1] == p[0])  # it moved, and came back


def test_adaptive_gives_out_the_nominal_twin_where_that_one_predicts_better():
    """hard_real: friction the regression cannot model drove its estimate to a nonsense
    model at t = 31.6 s and the twin on it off (ISE 15.1 against the twin's 0.0038).
    The bounds of a vendor's model (PRIOR) refuse that estimate, and the choice of the
    twin that has predicted what arrived better keeps adaptive at or below the twin."""
    from telerecon.engine import Case, run_cases
    from telerecon.local import adaptive as ad

    cfg = load_scenario("hard_real", {"sim.T": 40.0, "local.methods": ["twin", "adaptive"]}
                        ).config
    res = run_cases([Case("", {}, cfg)])[0]
    m = res.metrics
    assert m["adaptive"]["ise_q"] <= m["twin"]["ise_q"], (m["adaptive"], m["twin"])
    # the choice is made from the samples alone: a stream where the nominal twin was
    # nearer picks it, one where the identified twin was nearer picks that
    state = np.array([0.0, 0.0, -1.0, 0.0])
    out = np.empty(4, np.bool_)
    valid = np.array([False, True, True, True])
    taken = np.array([0, 5, 5, 9])  # a held sample counts once
    ad._select(valid, taken, np.array([0, 1.0, 9.0, 1.0]), np.array([0, 2.0, 0.0, 2.0]),
               0.99, state, out)
    assert out.tolist() == [False, True, True, True]
    ad._select(np.ones(1, np.bool_), np.array([10]), np.array([50.0]), np.array([0.0]),
               0.5, state, out[:1])
    assert not out[0]
