"""``nominal.mjcf``: the local side's own model file of the robot (issue 26, part 1).

The remote simulates ``robot.mjcf``; the observers, and the SMDO, use ``nominal.mjcf``
when it is set, with ``nominal.mass_scale`` and ``body_mass_scale`` on top.  "" (the
default) is the remote's file, and every number is what it was.  Real MuJoCo throughout.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

import numpy as np
import pytest

from telerecon.cache import remote_key
from telerecon.config import Config, ConfigError, apply_overrides, load_scenario
from telerecon.engine import Case, observe, run_cases, score
from telerecon.local.pipeline import LocalPipeline
from telerecon.remote.pipeline import FILES, RemotePipeline, remote_view
from telerecon.robot import resolve_mjcf
from telerecon.robot.nominal import build_nominal, nominal_mjcf

#: arm3_ideal, short: 1.5 s at d = 0.5 s, two methods and the MuJoCo nominal
ARM3 = {"sim.T": 1.5, "channel.delay": 0.5, "local.methods": ["proposed", "twin"]}
#: the plant's side of a remote chunk; eta_hat, tau_hat and qd_hat are the SMDO's, whose
#: model is the nominal one
PLANT = ("t", "q", "qd", "tau", "q_ref", "w")


def _arm3_copy(path, link2_mass: float = 0.7, j2_type: str = "hinge",
               names: dict[str, str] | None = None):
    """A copy of arm3.xml with link2's mass (kg) and joint j2's type replaced (a slide
    along x), and joints renamed by ``names`` (their motors follow)."""
    text = resolve_mjcf("arm3.xml").read_text()
    text = text.replace('mass="0.7"', f'mass="{link2_mass}"', 1)
    if j2_type != "hinge":
        text = text.replace('<joint name="j2"/>',
                            f'<joint name="j2" type="{j2_type}" axis="1 0 0"/>', 1)
    for old, new in (names or {}).items():
        text = text.replace(f'"{old}"', f'"{new}"')
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _metrics(cli, *args) -> dict:
    """The metrics of ``telerecon run ARGS`` (one case)."""
    out = cli("run", *args, "--headless", "--json")
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)["metrics"]


# ---------------------------------------------------------------------------- the default


def test_the_key_is_listed_and_defaults_to_the_remote_file(cli):
    line = next(ln for ln in cli("keys").stdout.splitlines() if ln.startswith("nominal.mjcf "))
    assert '""' in line and "robot.mjcf" in line
    cfg = Config()
    assert cfg.nominal.mjcf == "" and nominal_mjcf(cfg) == cfg.robot.mjcf
    assert FILES["nominal.mjcf"](remote_view(cfg)) is None  # nothing more is hashed


@pytest.mark.parametrize("preset, file, over", [
    ("ideal", "two_link_arm.xml", ["--set", "sim.T=1", "--set", "channel.delay=0.5"]),
    ("arm3_ideal", "arm3.xml", [f"--set={k}={json.dumps(v)}" for k, v in ARM3.items()])])
def test_the_remote_file_named_again_gives_the_same_numbers_bit_for_bit(cli, preset, file,
                                                                        over):
    """Every metric of a run with nominal.mjcf = the robot's own file equals the default's
    (the analytic two-link model, and the MuJoCo one built through MjSpec)."""
    assert _metrics(cli, preset, *over) == _metrics(cli, preset, *over,
                                                     "--set", f"nominal.mjcf={file}")


# ------------------------------------------------------------------------ another model


def test_another_nominal_file_changes_the_estimates_and_not_the_plant(tmp_path):
    vendor = _arm3_copy(tmp_path / "vendor.xml", link2_mass=0.9)
    base = load_scenario("arm3_ideal", ARM3).config
    other = apply_overrides(base, {"nominal.mjcf": str(vendor)})
    a, b = (run_cases([Case("", {}, c)])[0] for c in (base, other))
    for name in PLANT:
        np.testing.assert_array_equal(getattr(a.remote, name), getattr(b.remote, name))
    assert not np.array_equal(a.remote.tau_hat, b.remote.tau_hat)  # the SMDO's model
    for m in ARM3["local.methods"]:
        assert a.metrics[m]["ise_q"] != b.metrics[m]["ise_q"], m
        assert not np.array_equal(a.local.x1[m], b.local.x1[m]), m


def test_joint_names_may_differ(tmp_path):
    """Count, types and order make the same robot; a vendor's names do not matter (nor do
    the motors: the nominal model needs none).  The recording's paths take its names."""
    from telerecon.rrlog import joint_names

    vendor = _arm3_copy(tmp_path / "vendor.xml", names={"j1": "shoulder", "j2": "elbow",
                                                        "j3": "wrist"})
    vendor.write_text(vendor.read_text().split("<actuator>")[0] + "</mujoco>\n")
    base = load_scenario("arm3_ideal", ARM3).config
    named = apply_overrides(base, {"nominal.mjcf": str(vendor)})
    a, b = (run_cases([Case("", {}, c)], keep=False)[0] for c in (base, named))
    assert a.metrics == b.metrics
    assert joint_names(named) == ["shoulder", "elbow", "wrist"]
    assert joint_names(base) == ["j1", "j2", "j3"]


def test_the_recording_draws_the_estimates_on_the_nominal_arm(tmp_path):
    """The true arm and the reference on the remote's geometry, what arrived and the
    estimates on the local side's (here its link2 is 5 cm longer)."""
    import rerun as rr

    from telerecon.rrlog import RerunLogger

    vendor = _arm3_copy(tmp_path / "vendor.xml")
    vendor.write_text(vendor.read_text().replace('pos="0 0 -0.35"', 'pos="0 0 -0.4"', 1))
    cfg = load_scenario("arm3_ideal", {**ARM3, "nominal.mjcf": str(vendor)}).config
    cl = RerunLogger(rr.RecordingStream("nominal-arm"), [Case("", {}, cfg)]).logs[0]
    q = np.zeros((1, 3))
    tip = {"local": cl.kin.points(q)[0, -1, 2], "true": cl.kin_true.points(q)[0, -1, 2]}
    assert tip == pytest.approx({"local": -1.05, "true": -1.0})  # hanging down (m)


def test_the_mass_scales_apply_on_top_of_the_nominal_file(tmp_path):
    """link2 at 0.9 kg in the file, scaled by 0.7/0.9: the robot's own 0.7 kg again; and a
    body named only in the robot's file is no body of the nominal model."""
    vendor = _arm3_copy(tmp_path / "vendor.xml", link2_mass=0.9)
    base = load_scenario("arm3_ideal", {**ARM3, "nominal.mjcf": str(vendor)}).config
    scaled = apply_overrides(base, {"nominal.body_mass_scale": {"link2": 0.7 / 0.9},
                                    "nominal.mass_scale": 2.0})
    got = build_nominal(scaled).model.body_mass[1:]
    np.testing.assert_allclose(got, 2.0 * np.array([1.0, 0.7, 0.4]), rtol=1e-14)
    assert build_nominal(base).model.body_mass[2] == 0.9
    renamed = vendor.read_text().replace('"link3"', '"forearm"')
    vendor.write_text(renamed)
    with pytest.raises(ValueError, match="names no body 'link3'"):
        build_nominal(apply_overrides(base, {"nominal.body_mass_scale": {"link3": 0.5}}))


def test_the_analytic_model_checks_the_nominal_file_for_the_two_link_arm(tmp_path):
    """The analytic backend needs the two-link arm: it is nominal.mjcf that must be it."""
    two = resolve_mjcf("two_link_arm.xml").read_text()
    renamed = tmp_path / "renamed.xml"  # the same arm, its bodies named otherwise
    renamed.write_text(two.replace('"link_a"', '"upper"').replace('"link_b"', '"lower"'))
    over = {"sim.T": 1.0, "channel.delay": 0.5, "local.methods": ["proposed"]}
    # the remote's file is not the two-link arm by name; the nominal file is
    cfg = apply_overrides(Config(), {**over, "robot.mjcf": str(renamed),
                                     "nominal.mjcf": "two_link_arm.xml"})
    default = run_cases([Case("", {}, apply_overrides(Config(), over))])[0]
    got = run_cases([Case("", {}, cfg)])[0]
    assert got.metrics["proposed"] == default.metrics["proposed"]
    # and the other way round: a nominal file that is not the two-link arm is refused
    cfg = apply_overrides(Config(), {**over, "nominal.mjcf": str(renamed)})
    with pytest.raises(ConfigError, match=r"renamed\.xml needs nominal\.backend = 'mujoco'"):
        run_cases([Case("", {}, cfg)])


# ------------------------------------------------------- the local side, without the remote


def test_the_local_side_never_reads_the_remote_file(tmp_path):
    """The remote built and run; its robot.mjcf renamed away; the local side (the batch
    pipeline, observe, the scores, the online observers, a live local process's logger)
    builds and runs on nominal.mjcf alone, with the numbers it has with the file there."""
    from telerecon.live import _finish_logger, _part_logger
    from telerecon.local.online import OnlineLocal
    from telerecon.local.registry import BUILT_IN

    robot = _arm3_copy(tmp_path / "remote" / "arm.xml")
    vendor = _arm3_copy(tmp_path / "local" / "arm.xml", link2_mass=0.9)
    cfg = load_scenario("arm3_ideal", {**ARM3, "robot.mjcf": str(robot),
                                       "nominal.mjcf": str(vendor),
                                       "local.methods": list(BUILT_IN)}).config
    remote = RemotePipeline(cfg).step(cfg.steps)
    before = observe(cfg, remote)
    default = dataclasses.replace(cfg, nominal=dataclasses.replace(cfg.nominal, mjcf=""))
    os.rename(robot, robot.with_suffix(".away"))
    with pytest.raises(FileNotFoundError):  # the test can tell: the default reads it
        LocalPipeline(default)

    pipe = LocalPipeline(cfg)
    local = pipe.step(remote)
    chunked = observe(cfg, remote, chunk=500)  # every method at once
    for m in cfg.local.methods:
        np.testing.assert_array_equal(local.x1[m], before.x1[m])
        np.testing.assert_array_equal(chunked.x1[m], before.x1[m])
    assert pipe.parameter_truth == {"adaptive": None}  # the truth is the remote's file
    metrics = score(cfg, remote, local)
    assert all(np.isfinite(metrics[m]["ise_q"]) for m in ("proposed", "twin", "adaptive"))
    assert OnlineLocal(cfg).step(np.arange(3) * cfg.sim.dt).x1["proposed"].shape == (3, 3)
    logger, rec = _part_logger(cfg, "local", str(tmp_path / "local.rrd"), None, None, True)
    logger.on_local(remote.t, local)
    _finish_logger(logger, rec)
    assert (tmp_path / "local.rrd").stat().st_size > 0
    assert logger.logs[0].joints == ["j1", "j2", "j3"]
    assert "kin_true" not in vars(logger.logs[0])  # the remote's arm was never built


# ---------------------------------------------------------------------------- paths


def test_a_relative_path_is_taken_from_the_toml_file_that_names_it(tmp_path, monkeypatch):
    """From the TOML file's folder (and each file of an extend chain its own), [cases] too;
    from the current directory in --set and the API; else a bundled asset."""
    _arm3_copy(tmp_path / "base" / "vendor" / "arm.xml", link2_mass=0.9)
    _arm3_copy(tmp_path / "top" / "mine.xml", link2_mass=0.8)
    (tmp_path / "base" / "base.toml").write_text(
        '[scenario]\nextend = "arm3_ideal"\n[nominal]\nmjcf = "vendor/arm.xml"\n')
    (tmp_path / "top" / "top.toml").write_text(
        '[scenario]\nextend = "../base/base.toml"\n'
        '[cases]\n"nominal.mjcf" = ["mine.xml", "arm3.xml"]\n')
    (tmp_path / "top" / "wrong.toml").write_text(  # vendor/ is beside base.toml, not here
        '[scenario]\nextend = "arm3_ideal"\n[nominal]\nmjcf = "vendor/arm.xml"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    base = load_scenario(str(tmp_path / "base" / "base.toml"))
    assert base.config.nominal.mjcf == str(tmp_path / "base" / "vendor" / "arm.xml")
    top = load_scenario(str(tmp_path / "top" / "top.toml"))
    assert top.config.nominal.mjcf == base.config.nominal.mjcf  # the base's, resolved there
    assert [c.nominal.mjcf for _, _, c in top.expand()] == [
        str(tmp_path / "top" / "mine.xml"), "arm3.xml"]
    with pytest.raises(ConfigError, match=r"wrong\.toml: nominal\.mjcf 'vendor/arm\.xml' not "
                                          r"found: looked for .*top/vendor/arm\.xml"):
        load_scenario(str(tmp_path / "top" / "wrong.toml"))
    # --set and the API: from the current directory
    _arm3_copy(elsewhere / "here.xml")
    got = load_scenario("arm3_ideal", {"nominal.mjcf": "here.xml"}).config
    assert got.nominal.mjcf == str(elsewhere / "here.xml")
    assert apply_overrides(got, {"nominal.mjcf": "arm3.xml"}).nominal.mjcf == "arm3.xml"


# ---------------------------------------------------------------------------- bad input


def _one_line(out, *needles) -> str:
    assert out.returncode == 2, (out.returncode, out.stderr[-500:])
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr[-2000:]
    assert lines[0].startswith("telerecon: error: "), lines[0]
    assert "Traceback" not in out.stderr and out.stdout == ""
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


BAD = {
    "joint count": ("two_link_arm.xml", ["nominal.mjcf 'two_link_arm.xml' has 2 joints, the "
                                         "remote's robot 3 (robot.mjcf 'arm3.xml')"]),
    "not found": ("no_such_arm.xml", ["nominal.mjcf 'no_such_arm.xml' not found: looked for ",
                                      "no_such_arm.xml and among the bundled assets (arm3.xml"]),
    "a slide joint": ("slide.xml", ["slide.xml' joint 1 'elbow' is a slide joint, the remote's "
                                    "robot's joint 1 'j2' a hinge joint"]),
    "not MJCF": ("broken.xml", ["broken.xml': MuJoCo cannot load it (XML parse error"]),
    "a directory": (".", ["nominal.mjcf '.' is a directory"]),
}


@pytest.mark.parametrize("name", BAD)
def test_a_bad_nominal_file_is_one_line_and_leaves_nothing_behind(cli, tmp_path, monkeypatch,
                                                                   name):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("TELERECON_CACHE", raising=False)
    _arm3_copy(tmp_path / "slide.xml", j2_type="slide", names={"j2": "elbow"})
    (tmp_path / "broken.xml").write_text("<mujoco><worldbody><body")
    file, needles = BAD[name]
    before = sorted(p.name for p in tmp_path.iterdir())
    _one_line(cli("run", "arm3_ideal", "--set", "sim.T=1", "--set", "channel.delay=0.5",
                  "--set", f"nominal.mjcf={file}", "--save", "out.rrd"), *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    # from a TOML file: where a path is resolved, the file that names it is named too
    (tmp_path / "bad.toml").write_text(f'[scenario]\nextend = "arm3_ideal"\n[nominal]\n'
                                       f'mjcf = "{file}"\n')
    where = ["bad.toml: nominal.mjcf"] if name in ("not found", "a directory") else []
    _one_line(cli("run", "bad.toml", "--headless"), *needles, *where)


# ---------------------------------------------------------------------------- the key


def test_the_cache_key_changes_with_the_nominal_file_content(tmp_path):
    vendor = tmp_path / "vendor.xml"
    shutil.copy(resolve_mjcf("two_link_arm.xml"), vendor)
    default = apply_overrides(Config(), {"sim.T": 0.5, "channel.delay": 0.1})
    cfg = apply_overrides(default, {"nominal.mjcf": str(vendor)})
    assert FILES["nominal.mjcf"](remote_view(cfg)) == vendor
    k = remote_key(cfg)
    assert k != remote_key(default) and k == remote_key(cfg)
    vendor.write_text(vendor.read_text().replace("<mujoco", "<mujoco ", 1))
    assert remote_key(cfg) != k
