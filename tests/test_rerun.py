"""A run's recording, read back from the .rrd with the real Rerun SDK."""

import json

import mujoco
import numpy as np
import pytest
from conftest import run_cli

from telerecon import rrread
from telerecon.config import load_scenario
from telerecon.engine import scenario_cases
from telerecon.robot import compile_model, load_spec
from telerecon.rrlog import blueprint_entities

JOINTS = ("a", "b")
METHODS = ("proposed", "no_torque", "hgp")


def _run(path, *args):
    """``telerecon run ARGS --json --save PATH``, in this process."""
    out = run_cli("run", *args, "--json", "--save", str(path))
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _joints(path, entity):
    """(t, (N, 2)) from the per-joint entities ``entity/a`` and ``entity/b``."""
    cols = [rrread.read_scalars(path, f"{entity}/{j}") for j in JOINTS]
    np.testing.assert_array_equal(cols[0][0], cols[1][0])
    return cols[0][0], np.stack([c[1][:, 0] for c in cols], axis=1)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """compare at full rate (log.every = 1) on a short horizon."""
    path = tmp_path_factory.mktemp("rrd") / "compare.rrd"
    return path, _run(path, "compare", "--set", "sim.T=5", "--set", "log.every=1")


@pytest.fixture(scope="module")
def saved_default(tmp_path_factory):
    """ideal with the default decimation, 20 s with gravity off so nothing diverges."""
    path = tmp_path_factory.mktemp("rrd") / "ideal.rrd"
    return path, _run(path, "ideal", "--set", "sim.T=20", "--set", "sim.gravity=0")


@pytest.mark.process  # rerun rrd verify: the Rerun SDK's tool, a process
def test_file_verifies_and_holds_a_blueprint(saved, saved_default, tmp_path):
    # `rerun rrd verify` takes time superlinear in the rows of a file (7 s for `saved`,
    # 4 s for `saved_default`, 3 s for compare over 2 s at full rate): it checks two short
    # files of its own, one with the default decimation and one at full rate (log.every
    # = 1), each past its delay (the first-sample and divergence events are in them)
    decimated, full_rate = tmp_path / "decimated.rrd", tmp_path / "full_rate.rrd"
    _run(decimated, "ideal", "--set", "sim.T=5")
    _run(full_rate, "compare", "--set", "sim.T=1.2", "--set", "log.every=1")
    for path in (decimated, full_rate):
        code, line = rrread.verify(path)
        assert code == 0, line
        assert len(rrread.read_text_logs(path, "events")) >= 2
    for path in (saved[0], saved_default[0], decimated, full_rate):
        assert rrread.has_blueprint(path)
        assert not list(path.parent.glob(".*.partial*"))


def test_every_entity_the_blueprint_names_exists(saved):
    path, _ = saved
    entities = set(rrread.entity_paths(path))
    cases = scenario_cases(load_scenario("compare"))
    named = blueprint_entities(cases, list(JOINTS))
    assert len(named) > 30
    assert set(named) <= entities, set(named) - entities
    expected = {f"/{e}/{j}" for j in JOINTS for e in
                ("remote/q", "remote/qd", "remote/q_ref", "remote/tau", "smdo/tau_hat",
                 "smdo/eta_hat", "smdo/e2", "channel/q_d", "channel/qd_d", "channel/eta_d")}
    expected |= {f"/local/{m}/{s}/{j}" for m in METHODS for s in ("x1", "x2", "eps1", "eps2")
                 for j in JOINTS}
    expected |= {"/world/true", "/world/received", "/world/ref", "/events", "/channel/age"}
    expected |= {f"/world/{m}" for m in METHODS}
    assert expected <= entities


def test_blueprint_views_are_stored(saved):
    path, _ = saved
    views = rrread.blueprint_views(path)
    kinds = [v[0] for v in views]
    assert kinds.count("3D") == 1 and kinds.count("TextLog") == 1
    assert kinds.count("TimeSeries") == 12  # 5 quantities x 2 joints, e2, link age


def test_logged_series_reproduce_the_reported_ise(saved):
    path, data = saved
    t, q = _joints(path, "remote/q")
    assert len(t) == 5000
    np.testing.assert_allclose(t, np.arange(5000) * 0.001, atol=1e-12)
    np.testing.assert_allclose(q[0], [0.1, 0.1])
    for m in METHODS:
        _, x1 = _joints(path, f"local/{m}/x1")
        ise = float(np.sum((q - x1) ** 2) * 0.001)
        assert ise == pytest.approx(data["metrics"][m]["ise_q"], rel=1e-12)


def test_decimated_recording_recomputes_the_ise_within_a_tenth_percent(saved_default):
    path, data = saved_default
    t, q = _joints(path, "remote/q")
    dt_log = t[1] - t[0]
    assert dt_log == pytest.approx(0.01)  # log.every = 10
    for m in METHODS:
        _, x1 = _joints(path, f"local/{m}/x1")
        ise = float(np.sum((q - x1) ** 2) * dt_log)
        assert ise == pytest.approx(data["metrics"][m]["ise_q"], rel=1e-3)


def test_delayed_sample_starts_at_d_and_is_q_shifted(saved):
    path, _ = saved
    t, q = _joints(path, "remote/q")
    td, qd = _joints(path, "channel/q_d")
    assert td[0] == pytest.approx(1.0)
    np.testing.assert_array_equal(qd, q[: len(qd)])


def test_arm_tip_is_forward_kinematics_of_logged_q(saved):
    path, _ = saved
    t, q = _joints(path, "remote/q")
    strips = rrread.read_strips(path, "world/true")
    model = compile_model(load_spec("two_link_arm.xml"), 9.81, 0.001)
    data = mujoco.MjData(model)
    for i in (0, 1234, 4999):
        ts, pts = strips[i]
        assert ts == pytest.approx(t[i])
        # analytic forward kinematics of the point-mass arm in the x-z plane
        qa, qb = q[i]
        tip = np.array([-0.5 * np.sin(qa) - 0.5 * np.sin(qa + qb), 0.0,
                        -0.5 * np.cos(qa) - 0.5 * np.cos(qa + qb)])
        np.testing.assert_allclose(pts[-1], tip, atol=1e-6)  # float32 in the file
        data.qpos[:] = q[i]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(pts[1], data.xpos[2], atol=1e-6)


def test_events_mark_first_sample_and_divergence(tmp_path):
    path = tmp_path / "div.rrd"
    data = _run(path, "compare", "--set", "sim.T=5", "--set", "local.hgp_theta=3")
    logs = rrread.read_text_logs(path, "events")
    assert logs[0][0] == pytest.approx(1.0) and "first sample" in logs[0][2]
    t_div = data["metrics"]["hgp"]["diverged_at"]
    assert any("hgp diverged" in text and ts == pytest.approx(t_div) for ts, _, text in logs)
    # the diverged method's series end where it diverged, so the others keep the plots'
    # scale; a method that did not diverge runs to the end
    assert t_div < 4.0
    for entity in ("x1", "x2", "eps1"):
        t, v = _joints(path, f"local/hgp/{entity}")
        assert t.max() < t_div and np.all(np.isfinite(v)) and len(t) > 100
        t_ok, _ = _joints(path, f"local/proposed/{entity}")
        assert t_ok.max() > 4.9


def test_streamed_and_one_shot_recordings_hold_the_same_data(tmp_path):
    one, many = tmp_path / "one.rrd", tmp_path / "many.rrd"
    _run(one, "delays", "--set", "sim.T=4")
    _run(many, "delays", "--set", "sim.T=4", "--chunk", "37")
    ents = rrread.entity_paths(one)
    assert ents == rrread.entity_paths(many)
    assert "/delay_1.0/local/proposed/eps1/a" in ents and "/delay_3.0/world/true" in ents
    sa, sb = rrread.read_all_scalars(one), rrread.read_all_scalars(many)
    # 3 cases, 14 series x 2 joints, and the link's age
    assert sa.keys() == sb.keys() and len(sa) == 3 * ((10 + 4) * 2 + 1)
    for e, (ta, va) in sa.items():
        np.testing.assert_array_equal(ta, sb[e][0])
        np.testing.assert_array_equal(va, sb[e][1])
    sa = rrread.read_strips(one, "delay_2.0/world/proposed")
    sb = rrread.read_strips(many, "delay_2.0/world/proposed")
    assert len(sa) == len(sb) > 0
    for (t1, p1), (t2, p2) in zip(sa, sb, strict=True):
        assert t1 == t2
        np.testing.assert_array_equal(p1, p2)


def _chunks(path, entity):
    from rerun.chunk import RrdReader

    return [c for c in RrdReader(path).stream().filter(content=entity, is_static=False)]


def test_a_live_run_sends_few_large_chunks_with_the_same_data(tmp_path):
    """Live: 0.1 s chunks in, sends on the (fake) wall clock out; the data of a batch run."""
    from telerecon.engine import run_cases
    from telerecon.rrlog import ArmKinematics, RerunLogger, blueprint
    from telerecon.sinks import Sink

    cases = scenario_cases(load_scenario("compare", {"sim.T": 4.0}))
    now = [0.0]

    def clock():  # every chunk takes 0.02 s of "wall-clock time"
        now[0] += 0.02
        return now[0]

    sink = Sink("live", save=str(tmp_path / "live.rrd"))
    rec = sink.open(blueprint(cases, ArmKinematics(cases[0].config).joint_names))
    logger = RerunLogger(rec, cases, interval_s=0.1, clock=clock)
    run_cases(cases, 100, logger.on_chunk)  # 40 chunks of 0.1 s
    logger.flush()
    sink.close(True)
    one = tmp_path / "one.rrd"
    _run(one, "compare", "--set", "sim.T=4")
    # sends at most every 0.1 s once 100 samples (1 s of sim time) are in: 4, not 40
    assert len(_chunks(tmp_path / "live.rrd", "/remote/q/a")) == 4
    assert len(_chunks(one, "/remote/q/a")) == 1
    sa, sb = rrread.read_all_scalars(one), rrread.read_all_scalars(tmp_path / "live.rrd")
    assert sa.keys() == sb.keys() and len(sa) > 30
    for e, (ta, va) in sa.items():
        np.testing.assert_array_equal(ta, sb[e][0])
        np.testing.assert_array_equal(va, sb[e][1])


#: compare's methods but extrapolate2, which diverges at t = d: a diverged method's series
#: end there, and the estimate is of a run where every series runs to T
BOUNDED = '["proposed", "no_torque", "hgp", "hold", "extrapolate"]'


def test_the_size_estimate_matches_saved_files(tmp_path):
    import rerun as rr

    from telerecon.rrlog import RerunLogger

    full, default = tmp_path / "compare.rrd", tmp_path / "ideal.rrd"
    _run(full, "compare", "--set", "sim.T=5", "--set", "log.every=1",
         "--set", f"local.methods={BOUNDED}")
    _run(default, "ideal", "--set", "sim.T=20", "--set", "sim.gravity=0",
         "--set", f"local.methods={BOUNDED}")
    methods = json.loads(BOUNDED)
    # the fit is to the default log.every = 10 (within 5 %); at full rate the file is about
    # 10 % smaller than the estimate (closer samples compress better)
    for path, name, sets, lo, hi in (
            (full, "compare", {"sim.T": 5.0, "log.every": 1, "local.methods": methods},
             0.85, 0.95),
            (default, "ideal", {"sim.T": 20.0, "sim.gravity": 0.0, "local.methods": methods},
             0.95, 1.05)):
        cases = scenario_cases(load_scenario(name, sets))
        est = RerunLogger(rr.RecordingStream("estimate"), cases).estimated_bytes()
        assert lo < path.stat().st_size / est < hi, (name, path.stat().st_size, est)
