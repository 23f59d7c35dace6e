"""The metrics on trajectories small enough to compute by hand."""

import numpy as np
import pytest

from telerecon.metrics import method_metrics, smdo_metrics

DT = 0.01
N = 100  # 1 s
T = np.arange(N) * DT
PI = np.pi


def _metrics(e1, e2=None, delay=0.25, threshold=PI):
    q, qd = np.zeros((N, 2)), np.zeros((N, 2))
    x1 = q - e1
    x2 = qd - (np.zeros((N, 2)) if e2 is None else e2)
    return method_metrics(T, q, qd, x1, x2, DT, delay, threshold)


def test_ise_of_a_constant_error():
    e1 = np.tile([0.1, 0.2], (N, 1))
    e2 = np.tile([1.0, 0.0], (N, 1))
    m = _metrics(e1, e2)
    # sum over 100 rows of (0.1^2 + 0.2^2) times dt, and of 1^2 times dt
    assert m["ise_q"] == pytest.approx(100 * 0.05 * DT, rel=1e-12)
    assert m["ise_qd"] == pytest.approx(100 * 1.0 * DT, rel=1e-12)
    assert m["peak_q_err"] == pytest.approx(0.2)
    assert m["diverged"] is False and m["diverged_at"] is None


def test_ise_counts_every_row_and_the_peak_only_after_twice_the_delay():
    e1 = np.zeros((N, 2))
    e1[10, 0] = 0.5  # t = 0.1, before 2d = 0.5: in the ISE, not in the peak
    e1[49, 1] = -0.4  # t = 0.49: still before
    e1[50, 1] = -0.3  # t = 0.5: the first row that counts for the peak
    e1[80, 0] = 0.1
    m = _metrics(e1)
    assert m["ise_q"] == pytest.approx((0.25 + 0.16 + 0.09 + 0.01) * DT, rel=1e-12)
    assert m["ise_qd"] == 0.0
    assert m["peak_q_err"] == pytest.approx(0.3)


def test_a_ramp_error_integrates_to_its_sum_of_squares():
    e = T * 0.5  # e(t) = t / 2 on joint a
    e1 = np.stack([e, np.zeros(N)], axis=1)
    m = _metrics(e1, delay=0.0)
    assert m["ise_q"] == pytest.approx(0.25 * DT ** 3 * sum(i * i for i in range(N)), rel=1e-12)
    assert m["peak_q_err"] == pytest.approx(0.5 * (N - 1) * DT)


def test_divergence_time_is_the_first_row_beyond_the_threshold():
    e1 = np.zeros((N, 2))
    e1[30, 1] = PI  # at the threshold: not beyond it
    e1[70, 1] = -4.0
    e1[90, 0] = 10.0
    m = _metrics(e1)
    assert m == {"ise_q": None, "ise_qd": None, "peak_q_err": None, "diverged": True,
                 "diverged_at": pytest.approx(0.7)}
    assert m["diverged_at"] == round(0.7, 9)
    e1[30, 1] = PI + 1e-9
    assert _metrics(e1)["diverged_at"] == pytest.approx(0.3)
    assert _metrics(e1, threshold=20.0)["diverged"] is False


def test_nan_is_divergence():
    e1 = np.zeros((N, 2))
    e1[42, 0] = np.nan
    m = _metrics(e1)
    assert m["diverged"] is True and m["diverged_at"] == pytest.approx(0.42)


def test_no_peak_when_the_run_ends_before_twice_the_delay():
    e1 = np.full((N, 2), 0.1)
    m = _metrics(e1, delay=0.5)  # 2d = 1.0 s = the horizon
    assert m["peak_q_err"] is None and m["ise_q"] == pytest.approx(100 * 0.02 * DT)
    assert _metrics(e1, delay=0.495)["peak_q_err"] == pytest.approx(0.1)  # the last row


def test_settled_torque_error_is_relative_to_the_rms_torque():
    tau = np.tile([2.0, 0.0], (N, 1))
    tau[:, 1] = np.where(T < 0.5, 0.0, 1.0)
    tau_hat = tau.copy()
    tau_hat[:50, 0] = 1.0  # wrong by 1 before 2d = 0.5 s, exact after
    tau_hat[:, 1] = 0.5 * tau[:, 1]  # half of it throughout
    m = smdo_metrics(T, tau, tau_hat, 0.25)
    # joint a: sqrt(50 * 1 / (100 * 4)); joint b: sqrt(50 * 0.25 / (50 * 1))
    assert m["tau_rel_rmse"] == pytest.approx([np.sqrt(50 / 400), 0.5], rel=1e-12)
    assert m["tau_rel_rmse_settled"] == pytest.approx([0.0, 0.5], rel=1e-12)


def test_torque_error_of_a_joint_without_torque_is_none():
    tau = np.zeros((N, 2))
    tau[:, 0] = 1.0
    m = smdo_metrics(T, tau, np.zeros((N, 2)), 0.25)
    assert m["tau_rel_rmse"] == [pytest.approx(1.0), None]
    assert m["tau_rel_rmse_settled"] == [pytest.approx(1.0), None]
    m = smdo_metrics(T, tau, np.zeros((N, 2)), 0.5)  # nothing settles within the run
    assert m["tau_rel_rmse_settled"] is None
