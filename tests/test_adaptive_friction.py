"""``adaptive`` with ``local.adaptive_parameters = "friction"``: the two-link arm's base
parameters and each joint's viscous and Coulomb friction (docs/BEYOND.md)."""

import numpy as np
import pytest

import telerecon as tr
from telerecon.config import ConfigError, apply_overrides, load_scenario
from telerecon.local.adaptive import FRICTION_NAMES, true_parameters
from telerecon.local.pipeline import LocalPipeline
from telerecon.robot.regressor import NPI, V0, TwoLinkBaseModel, base_accel, base_parameters

#: hard_real's arm (two_link_real.xml: damping 0.5, 0.3; frictionloss 0.2, 0.06) with
#: perfect sensors and a clean link: what is left between the nominal model and the
#: remote is the arm's parameters and its friction
CLEAN = {"sensor.resolution": 0.0, "sensor.velocity": "true", "channel.rate": 0.0,
         "channel.loss": 0.0, "channel.jitter": 0.0, "sim.T": 20.0}


def _config(parameters: str, methods: list[str]):
    return load_scenario("hard_real", {**CLEAN, "local.methods": methods,
                                       "local.adaptive_parameters": parameters}).config


@pytest.fixture(scope="module")
def runs():
    """The friction and the scale-only identification, side by side on one plant run
    (the parameters are local keys)."""
    out = tr.run({"friction": _config("friction", ["twin", "adaptive"]),
                  "scale": _config("scale", ["adaptive"])})
    assert out[0].remote is out[1].remote
    return {r.label: r for r in out}


@pytest.fixture(scope="module")
def friction(runs):
    return runs["friction"]


def test_friction_makes_adaptive_beat_the_twin_more_than_scale_can(runs):
    """The base parameters alone are misled by the friction they cannot take (before the
    gate on their a priori error and the stiffness check, their twin drove off: 1.3 x
    twin, then diverged at 12.4 s); gated, they no longer do worse than the twin, and
    with friction identified adaptive halves the twin's error (0.00060 against 0.00122
    and 0.00092 for scale alone when written)."""
    twin = runs["friction"].metrics["twin"]["ise_q"]
    with_friction = runs["friction"].metrics["adaptive"]["ise_q"]
    without = runs["scale"].metrics["adaptive"]
    assert not without["diverged"] and without["ise_q"] <= twin
    assert with_friction <= 0.5 * twin
    assert with_friction < 0.8 * without["ise_q"]


def test_the_friction_identified_dissipates_and_is_of_the_right_size(friction):
    p = friction.local.params["adaptive"]
    truth = true_parameters(friction.config)
    assert p.shape[1] == len(FRICTION_NAMES) == len(truth) == NPI + 4 + 2
    np.testing.assert_array_equal(truth[NPI:NPI + 4], [0.5, 0.3, 0.2, 0.06])
    last = p[-1]
    assert np.all(last[NPI:NPI + 4] >= 0.0)  # b, f >= 0 whatever the data say
    f = last[NPI + 2:NPI + 4]
    # the Coulomb friction is found on both joints (MuJoCo's frictionloss is a soft
    # constraint, the model's a smooth sign: the same size, not the same number)
    assert np.all(f > 0.4 * truth[NPI + 2:NPI + 4]) and np.all(f < 2.5 * truth[NPI + 2:NPI + 4])
    # and the base parameters come closer to the truth than the nominal's
    nominal = friction.local.params["adaptive"][0]
    err = np.abs(last[:NPI] - truth[:NPI]) / truth[:NPI]
    err0 = np.abs(nominal[:NPI] - truth[:NPI]) / truth[:NPI]
    assert err.max() < err0.max()


def test_friction_is_a_parameter_of_the_model_only_when_asked():
    pi = base_parameters(1.0, 0.5, 0.5, 0.5, 9.81)
    q, qd, u = np.array([0.3, -0.7]), np.array([1.1, -0.4]), np.array([2.0, -1.5])
    old, zero, fr = np.empty(2), np.empty(2), np.empty(2)
    base_accel(q, qd, u, pi, old)
    base_accel(q, qd, u, np.r_[pi, 0.0, 0.0, 0.0, 0.0], zero)
    np.testing.assert_array_equal(zero, old)  # no friction: the same numbers bit for bit
    b, f = np.array([0.5, 0.3]), np.array([0.2, 0.06])
    base_accel(q, qd, u, np.r_[pi, b, f], fr)
    base_accel(q, qd, u - b * qd - f * np.tanh(qd / V0), pi, old)
    np.testing.assert_allclose(fr, old, rtol=1e-13)
    m = TwoLinkBaseModel(np.r_[pi, b, f])
    assert m.friction and not TwoLinkBaseModel(pi).friction
    with pytest.raises(ValueError):
        TwoLinkBaseModel(pi[:4])


def test_friction_truth_and_the_default_stay_as_they_were():
    # the preset identifies friction; the default ("scale") has no friction columns
    assert load_scenario("hard_real").config.local.adaptive_parameters == "friction"
    cfg = load_scenario("hard_real", {"local.adaptive_parameters": "scale"}).config
    assert len(true_parameters(cfg)) == NPI + 2
    obs = LocalPipeline(apply_overrides(cfg, {"local.methods": ["adaptive"]})).observers
    assert obs["adaptive"].model.pi.shape == (NPI,)
    fr = apply_overrides(cfg, {"local.methods": ["adaptive"],
                               "local.adaptive_parameters": "friction"})
    a = LocalPipeline(fr).observers["adaptive"]
    assert a.parameter_names == FRICTION_NAMES and len(a.nominal) == NPI + 4 + 2
    np.testing.assert_array_equal(a.nominal[NPI:NPI + 4], 0.0)
    assert a.model.pi.shape == (NPI + 4,) and len(true_parameters(fr)) == NPI + 4 + 2
    with pytest.raises(ConfigError):
        apply_overrides(cfg, {"local.adaptive_parameters": "masses"})
