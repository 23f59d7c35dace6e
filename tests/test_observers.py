"""The local observers: exactness at d = 0, the window sum, chunking, both backends."""

import sys

import mujoco
import numpy as np
import pytest

from telerecon.config import Config, apply_overrides
from telerecon.engine import simulate_remote
from telerecon.local import Observer
from telerecon.local.observers import _observe
from telerecon.robot import MujocoModel, TwoLinkModel, compile_model, load_spec
from telerecon.robot.nominal import build_nominal

DT = 0.001


def _received(remote, D, true_torque=False, k=0.1, g=0.0):
    """What a D-step constant delay delivers (built by hand, independent of channel/).

    With ``true_torque`` the link carries the plant's real tau (and eta = k^-1 M^-1 tau)
    instead of the SMDO's estimates.
    """
    n = len(remote.t)
    if true_torque:
        M = TwoLinkModel(1.0, 0.5, 0.5, 0.5, g).mass_matrix_batch(remote.q)
        eta = np.linalg.solve(M, remote.tau[..., None])[..., 0] / k
        tau = remote.tau
    else:
        eta, tau = remote.eta_hat, remote.tau_hat
    out = {}
    for key, v in (("q", remote.q), ("qd", remote.qd), ("eta_hat", eta), ("tau_hat", tau)):
        shifted = np.zeros_like(v)
        shifted[D:] = v[: n - D]
        out[key] = shifted
    out["valid"] = np.arange(n) >= D
    return out


@pytest.fixture(scope="module", params=[0.0, 9.81], ids=["g0", "g9.81"])
def remote(request):
    cfg = apply_overrides(Config(), {"sim.T": 5.0, "sim.gravity": request.param,
                                     "channel.delay": 0.0})
    return cfg, simulate_remote(cfg)


@pytest.mark.parametrize("method", ["proposed", "hgp"])
def test_d0_perfect_model_true_torque_tracks_to_rounding(remote, method):
    cfg, r = remote
    rx = _received(r, 0, true_torque=True, g=cfg.sim.gravity)
    obs = Observer(method, build_nominal(cfg), 0, DT, cfg.sim.q0, cfg.sim.qd0, Kp=20,
                   alpha=0.4, k=0.1, theta=0.3, torque_input="tau")
    out = obs.step(rx)
    assert np.abs(out.x1 - r.q).max() < 1e-9
    assert np.abs(out.x2 - r.qd).max() < 1e-8
    assert np.abs(r.q - r.q[0]).max() > 0.05  # the arm did move


def test_d0_with_eta_input_is_close_but_not_exact(remote):
    """k etahat_d is held over the step while M^-1(q) tau is not: a small, O(dt) error."""
    cfg, r = remote
    out = Observer("proposed", build_nominal(cfg), 0, DT, cfg.sim.q0, cfg.sim.qd0, 20, 0.4,
                   0.1).step(_received(r, 0, true_torque=True, g=cfg.sim.gravity))
    err = np.abs(out.x1 - r.q).max()
    assert 1e-12 < err < 1e-4


def _reference_predictive(rx, model, D, Kp, alpha, k, q0, qd0, use_eta=True):
    """A plain, slow implementation of eq. 16: the window integral summed in full each step."""
    n = len(rx["valid"])
    x1, x2 = np.array(q0, float), np.array(qd0, float)
    X1, X2, G = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
    for i in range(n):
        X1[i], X2[i] = x1, x2
        if rx["valid"][i]:
            x1d, x2d = (X1[i - D], X2[i - D]) if D else (x1, x2)
            window = G[max(0, i - D):i].sum(axis=0) * DT if D else 0.0
            eta = rx["eta_hat"][i] if use_eta else 0.0
            rd = (rx["qd"][i] - x2d) + alpha * (rx["q"][i] - x1d) - window
            a2 = k * eta + Kp * rd
            G[i] = Kp * rd + k * eta
        else:
            a2 = np.zeros(2)

        def f(y1, y2, a2=a2):
            return y2, model.accel(y1, y2) + a2

        k1 = f(x1, x2)
        k2 = f(x1 + DT / 2 * k1[0], x2 + DT / 2 * k1[1])
        k3 = f(x1 + DT / 2 * k2[0], x2 + DT / 2 * k2[1])
        k4 = f(x1 + DT * k3[0], x2 + DT * k3[1])
        x1 = x1 + DT / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 = x2 + DT / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return X1, X2


@pytest.mark.parametrize(("method", "D"), [("proposed", 0), ("proposed", 250),
                                           ("no_torque", 250)])
def test_matches_plain_reference_implementation(remote, method, D):
    cfg, r = remote
    rx = _received(r, D)
    rx = {k: v[:2000] for k, v in rx.items()}
    model = build_nominal(cfg)
    ref1, ref2 = _reference_predictive(rx, model, D, 20.0, 0.4, 0.1, cfg.sim.q0, cfg.sim.qd0,
                                       use_eta=method == "proposed")
    out = Observer(method, model, D, DT, cfg.sim.q0, cfg.sim.qd0, 20.0, 0.4, 0.1).step(rx)
    np.testing.assert_allclose(out.x1, ref1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.x2, ref2, rtol=0, atol=1e-11)


@pytest.mark.parametrize("method", ["proposed", "no_torque", "hgp"])
def test_chunked_equals_one_shot_bit_for_bit(remote, method):
    cfg, r = remote
    rx = _received(r, 700)
    model = build_nominal(cfg)

    def make():
        return Observer(method, model, 700, DT, cfg.sim.q0, cfg.sim.qd0, 20, 0.4, 0.1, 0.3)

    one = make().step(rx)
    obs = make()
    cuts = [0, 1, 13, 699, 700, 701, 2500, len(rx["valid"])]
    parts = [obs.step({k: v[a:b] for k, v in rx.items()})
             for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    np.testing.assert_array_equal(np.concatenate([p.x1 for p in parts]), one.x1)
    np.testing.assert_array_equal(np.concatenate([p.x2 for p in parts]), one.x2)


def test_mujoco_backend_agrees_with_analytic():
    """Observers driven by the MuJoCo-computed nominal model and by the analytic one agree."""
    cfg = apply_overrides(Config(), {"sim.T": 2.0, "channel.delay": 0.5, "nominal.m_a": 0.5,
                                 "nominal.m_b": 0.3, "nominal.l_a": 0.4, "nominal.l_b": 0.4})
    r = simulate_remote(cfg)
    rx = _received(r, 500)
    outs = {}
    for backend in ("analytic", "mujoco"):
        c = apply_overrides(cfg, {"nominal.backend": backend})
        model = build_nominal(c)
        assert model.compiled  # MuJoCo through its C API from numba, the arm analytically
        outs[backend] = Observer("proposed", model, 500, DT, c.sim.q0, c.sim.qd0, 20, 0.4,
                                 0.1).step(rx)
    np.testing.assert_allclose(outs["mujoco"].x1, outs["analytic"].x1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(outs["mujoco"].x2, outs["analytic"].x2, rtol=0, atol=1e-9)
    # the interpreted loop through the Python bindings gives the same numbers
    mj = build_nominal(apply_overrides(cfg, {"nominal.backend": "mujoco"}))
    short = {k: v[:800] for k, v in rx.items()}
    obs = Observer("proposed", _BindingsOnly(mj.model), 500, DT, cfg.sim.q0, cfg.sim.qd0, 20,
                   0.4, 0.1)
    assert obs.kernel_name == "interpreted" and not obs.compiled
    slow = obs.step(short)
    np.testing.assert_allclose(slow.x1, outs["mujoco"].x1[:800], rtol=0, atol=1e-12)


class _BindingsOnly(MujocoModel):
    """MuJoCo through its Python bindings only, as where its C library cannot be found."""

    @property
    def compiled(self) -> bool:
        return False

    @property
    def accel_kernel(self):
        def accel(q, qd, u, params, out):
            d = self.data
            d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, qd, u
            mujoco.mj_forward(self.model, d)
            out[:] = d.qacc

        return accel, np.zeros(0)


def _sines(t):
    """A two-joint reference (rad, rad/s)."""
    return np.stack([np.sin(t), 0.5 * np.sin(2 * t)], 1), np.stack([np.cos(t), np.cos(2 * t)], 1)


def test_kernel_choice():
    """``kernel`` picks the loop; the compiled and interpreted loops agree bit for bit."""
    model = TwoLinkModel(1, 0.5, 0.5, 0.5, 9.81)
    n = 400
    rng = np.random.default_rng(0)
    rx = {"q": rng.normal(size=(n, 2)) * 0.1, "qd": rng.normal(size=(n, 2)) * 0.1,
          "eta_hat": rng.normal(size=(n, 2)), "tau_hat": rng.normal(size=(n, 2)),
          "valid": np.arange(n) >= 50}
    outs = {}
    for kernel in ("auto", "compiled", "interpreted"):
        for method in ("proposed", "no_torque", "hgp", "twin"):
            obs = Observer(method, model, 50, DT, [0.1, 0.1], [0, 0], 20, 0.4, 0.1, 0.3,
                           pd=(30.0, 5.0), reference=_sines, kernel=kernel)
            assert obs.kernel_name == ("interpreted" if kernel == "interpreted" else "compiled")
            outs[kernel, method] = obs.step(rx)
    for method in ("proposed", "no_torque", "hgp", "twin"):
        for kernel in ("compiled", "interpreted"):
            np.testing.assert_array_equal(outs[kernel, method].x1, outs["auto", method].x1)
            np.testing.assert_array_equal(outs[kernel, method].x2, outs["auto", method].x2)
    with pytest.raises(ValueError, match="no compiled observer loop"):
        Observer("proposed", _BindingsOnly(compile_model(load_spec("two_link_arm.xml"), 0.0, DT)),
                 0, DT, [0, 0], [0, 0], 20, 0.4, 0.1, kernel="compiled")
    with pytest.raises(ValueError, match="kernel is one of"):
        Observer("proposed", model, 0, DT, [0, 0], [0, 0], 20, 0.4, 0.1, kernel="jit")


@pytest.mark.parametrize("method", ["proposed", "hgp"])
def test_cost_per_step_does_not_grow_with_delay(method):
    """Count the lines the (interpreted) observer loop executes per step: equal for any d.

    Not a timing: the same source the compiled path runs, traced line by line.
    """
    model = TwoLinkModel(1, 0.5, 0.5, 0.5, 9.81)
    counts = {}
    for D in (5, 3000):
        n = D + 200
        rng = np.random.default_rng(0)
        rx = {"q": rng.normal(size=(n, 2)) * 0.1, "qd": rng.normal(size=(n, 2)) * 0.1,
              "eta_hat": rng.normal(size=(n, 2)), "tau_hat": rng.normal(size=(n, 2)),
              "valid": np.arange(n) >= D}
        # the interpreted twin of the compiled loop
        obs = Observer(method, model, D, DT, [0.1, 0.1], [0, 0], 20, 0.4, 0.1, 0.3,
                       kernel="interpreted")
        obs.step({k: v[:D] for k, v in rx.items()})  # fill the window first
        lines = 0

        def tracer(frame, event, arg):
            nonlocal lines
            if frame.f_code is _observe.__code__:  # shared by the copies
                if event == "line":
                    lines += 1
                return tracer
            return None

        sys.settrace(tracer)
        try:
            obs.step({k: v[D:] for k, v in rx.items()})
        finally:
            sys.settrace(None)
        counts[D] = lines
    assert counts[5] == counts[3000] > 0


def test_blowup_is_frozen_not_nan():
    model = TwoLinkModel(1, 0.5, 0.5, 0.5, 0.0)
    n = 3000
    rx = {"q": np.full((n, 2), 1.0), "qd": np.zeros((n, 2)), "eta_hat": np.zeros((n, 2)),
          "tau_hat": np.zeros((n, 2)), "valid": np.ones(n, bool)}
    obs = Observer("hgp", model, 100, DT, [0, 0], [0, 0], 1, 0.4, 0.1, theta=400.0)
    out = obs.step(rx)
    assert np.isfinite(out.x1).all() and np.isfinite(out.x2).all()
    assert obs.blown_at is not None
    assert (out.x1[obs.blown_at + 1:] == out.x1[obs.blown_at + 1]).all()


def test_mujoco_model_built_from_the_asset():
    mj = MujocoModel(compile_model(load_spec("two_link_arm.xml"), 9.81, DT))
    assert mj.n == 2 and mj.compiled
