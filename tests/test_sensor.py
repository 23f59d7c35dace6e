"""The remote's sensors (remote/sensor.py, the [sensor] table): quantised, noisy angles and
velocities from the angle's differences, used by the PD law, the SMDO and the link; the
metrics keep the true state.  Real MuJoCo runs, checked against the formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from telerecon.config import Config, apply_overrides
from telerecon.engine import Case, observe, run_cases, simulate_remote
from telerecon.remote.pd import PDLaw

RES = 2 * math.pi / 2**17  # a 17-bit encoder
BASE = {"sim.T": 2.0, "channel.delay": 0.1, "disturbance.amplitude": 0.2,
        "local.methods": ["twin", "hold", "extrapolate"]}


def _cfg(**sensor) -> Config:
    return apply_overrides(Config(), {**BASE, **{f"sensor.{k}": v for k, v in sensor.items()}})


def test_perfect_sensors_are_the_true_state_itself():
    r = simulate_remote(_cfg())
    assert r.q_m is r.q and r.qd_m is r.qd


def test_an_encoder_truncates_the_angle_to_its_count():
    r = simulate_remote(_cfg(resolution=RES))
    counts = r.q_m / RES
    np.testing.assert_array_equal(r.q_m, RES * np.floor(r.q / RES))
    assert np.abs(counts - np.rint(counts)).max() < 1e-6
    assert 0 <= (r.q - r.q_m).min() and (r.q - r.q_m).max() < RES
    np.testing.assert_array_equal(r.qd_m, r.qd)  # velocity "true": untouched


def test_velocity_by_difference_and_filtered():
    dt = 0.001
    d = simulate_remote(_cfg(resolution=RES, velocity="difference"))
    np.testing.assert_array_equal(d.qd_m[0], [0.0, 0.0])  # sim.qd0, the known start
    np.testing.assert_array_equal(d.qd_m[1:], (d.q_m[1:] - d.q_m[:-1]) / dt)
    # a difference of 17-bit counts at 1 kHz is a multiple of 0.048 rad/s
    assert np.abs(d.qd_m - d.qd).max() > 0.02
    f = simulate_remote(_cfg(resolution=RES, velocity="filtered", velocity_cutoff=20.0))
    a = 1 - math.exp(-2 * math.pi * 20.0 * dt)
    v = np.zeros(2)
    want = [v.copy()]
    for i in range(1, len(f.q_m)):
        v = v + a * ((f.q_m[i] - f.q_m[i - 1]) / dt - v)
        want.append(v.copy())
    np.testing.assert_allclose(f.qd_m, np.array(want), rtol=0, atol=1e-12)
    # the low-pass removes most of the quantisation's velocity noise
    settled = slice(200, None)
    err_d = np.sqrt(np.mean((d.qd_m - d.qd)[settled] ** 2))
    err_f = np.sqrt(np.mean((f.qd_m - f.qd)[settled] ** 2))
    assert err_f < 0.5 * err_d, (err_f, err_d)


def test_noise_has_its_standard_deviation_and_a_stream_of_its_own():
    quiet = simulate_remote(_cfg())
    noisy = simulate_remote(_cfg(q_noise=1e-3, qd_noise=1e-2))
    np.testing.assert_array_equal(noisy.w, quiet.w)  # the disturbance's stream is untouched
    assert np.std(noisy.q_m - noisy.q) == pytest.approx(1e-3, rel=0.05)
    assert np.std(noisy.qd_m - noisy.qd) == pytest.approx(1e-2, rel=0.05)
    other = simulate_remote(apply_overrides(_cfg(q_noise=1e-3, qd_noise=1e-2), {"sim.seed": 1}))
    assert not np.array_equal(other.q_m - other.q, noisy.q_m - noisy.q)


def test_the_pd_law_and_the_smdo_use_what_was_measured():
    from telerecon.remote.pipeline import RemotePipeline

    cfg = _cfg(resolution=RES, velocity="filtered", q_noise=2e-4)
    r = simulate_remote(cfg)
    pd = PDLaw(cfg.controller.kp, cfg.controller.kd, 2)
    qd_ref = RemotePipeline(cfg).plant.reference(r.t)[1]
    # the loop's own operation order: PD on the measurement, plus the disturbance
    np.testing.assert_array_equal(r.tau, pd.torque(r.q_ref, r.q_m, qd_ref, r.qd_m) + r.w)
    assert np.abs(r.tau - pd.torque(r.q_ref, r.q, qd_ref, r.qd) - r.w).max() > 1e-4
    smdo = RemotePipeline(cfg).smdo
    e = smdo.step(r.q_m, r.qd_m)
    np.testing.assert_array_equal(e.eta_hat, r.eta_hat)


def test_the_link_sends_the_measurement_and_the_metrics_score_the_truth():
    cfg = _cfg(resolution=RES, velocity="difference", q_noise=1e-4)
    r = simulate_remote(cfg)
    loc = observe(cfg, r)
    D = cfg.delay_steps
    np.testing.assert_array_equal(loc.q_d[D:], r.q_m[:-D])
    res = run_cases([Case("", {}, cfg)])[0]
    dt = cfg.sim.dt
    late = np.arange(len(r.t)) >= 2 * D  # hold's error against the true angle
    e = r.q - res.local.x1["hold"]
    assert res.metrics["hold"]["peak_q_err"] == pytest.approx(np.abs(e[late]).max(), rel=1e-12)
    assert res.metrics["hold"]["ise_q"] == pytest.approx(np.sum(e ** 2) * dt, rel=1e-9)


@pytest.mark.parametrize("chunk", [1, 7, 500])
def test_any_chunking_gives_the_same_numbers_bit_for_bit(chunk):
    cfg = _cfg(resolution=RES, velocity="filtered", q_noise=1e-4, qd_noise=1e-3)
    batch = simulate_remote(cfg)
    parts = simulate_remote(cfg, chunk=chunk)
    for name, v in batch.arrays().items():
        np.testing.assert_array_equal(v, getattr(parts, name), err_msg=name)


def test_the_python_loop_equals_the_compiled_one():
    from telerecon.config import SensorConfig
    from telerecon.remote.plant import Plant
    from telerecon.remote.reference import PaperReference
    from telerecon.remote.sensor import SENSOR_STREAM, Sensors

    def plant(compiled):
        s = Sensors(SensorConfig(1e-4, 1e-3, RES, "filtered", 30.0), 2, 0.001, [0.0, 0.0],
                    np.random.default_rng([0, SENSOR_STREAM]))
        return Plant("two_link_arm.xml", 0.001, 9.81, [0.1, 0.1], [0.0, 0.0], 30.0, 10.0,
                     PaperReference(), 0.1, np.random.default_rng(0), compiled=compiled,
                     sensors=s)

    a, b = plant(True).step(1500), plant(False).step(1500)
    for name in ("q", "qd", "tau", "q_m", "qd_m"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_the_remote_cache_keeps_and_replays_the_measurements(tmp_path):
    from telerecon.cache import RemoteCache

    cfg = _cfg(resolution=RES, velocity="difference")
    first = run_cases([Case("", {}, cfg)], cache=RemoteCache(tmp_path))[0]
    again = run_cases([Case("", {}, cfg)], cache=RemoteCache(tmp_path))[0]
    assert again.remote_source == "disk" and again.metrics == first.metrics
    np.testing.assert_array_equal(again.remote.q_m, first.remote.q_m)
    perfect = run_cases([Case("", {}, _cfg())], cache=RemoteCache(tmp_path))[0]
    back = run_cases([Case("", {}, _cfg())], cache=RemoteCache(tmp_path))[0]
    assert back.remote_source == "disk" and back.remote.q_m is back.remote.q
    assert back.metrics == perfect.metrics


@pytest.mark.parametrize("sets, needle", [
    (["sensor.q_noise=-1e-3"], "sensor.q_noise must be non-negative"),
    (["sensor.resolution=nan"], "sensor.resolution must be finite"),
    (["sensor.qd_noise=inf"], "sensor.qd_noise must be finite"),
    (["sensor.velocity=diference"], "did you mean 'difference'?"),
    (["sensor.velocity=filtered", "sensor.velocity_cutoff=600"],
     "at most half the sample rate, 1/(2 sim.dt) = 500 Hz"),
    (["sensor.velocity=filtered", "sensor.velocity_cutoff=0"], "must be above 0"),
    (["sensor.velocity=filtered", "sensor.velocity_cutoff=100", "sim.dt=0.01"],
     "= 50 Hz"),
])
def test_bad_sensor_values_are_one_line_and_exit_2(cli, tmp_path, monkeypatch, sets, needle):
    monkeypatch.chdir(tmp_path)
    args = ["run", "ideal", "--headless", "--set", "sim.T=3"]
    for s in sets:
        args += ["--set", s]
    out = cli(*args)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("telerecon: error: "), out.stderr
    assert needle in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == [] and out.stdout == ""
