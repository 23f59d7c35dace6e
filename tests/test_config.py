"""Config validation in process: every rule of ``validate``, ``--set`` parsing, unknown keys
with suggestions, and ``[cases]``."""

import re

import pytest

from telerecon.config import (
    Config,
    ConfigError,
    apply_overrides,
    load_scenario,
    parse_set,
    parse_value,
    valid_keys,
)

# one override set per rule of validate(), and the message that names the problem
RULES = [
    ({"sim.dt": 0.0}, "sim.dt must be positive"),
    ({"sim.dt": -0.001}, "sim.dt must be positive"),
    ({"sim.T": 0.0}, "sim.T must be positive"),
    ({"sim.T": 10.0005}, "sim.T (10.0005) must be a multiple of sim.dt (0.001)"),
    ({"sim.seed": -1}, "sim.seed must be non-negative"),
    ({"channel.delay": -0.5}, "channel.delay must be non-negative"),
    ({"channel.delay": 1.0005}, "must be a multiple of sim.dt (0.001 s): the constant-delay"),
    ({"channel.delay": 100.0}, "channel.delay (100.0 s) must be shorter than sim.T (100.0 s)"),
    ({"channel.loss": 1.0}, "channel.loss must be in [0, 1), got 1.0"),
    ({"channel.loss": -0.1}, "channel.loss must be in [0, 1)"),
    ({"channel.loss_burst": 0.5}, "channel.loss_burst must be at least 1 packet"),
    ({"channel.jitter": -0.01}, "channel.jitter, channel.rate and channel.delay_frequency must"),
    ({"channel.rate": -1.0}, "channel.jitter, channel.rate and channel.delay_frequency must"),
    ({"channel.delay_frequency": -1.0}, "channel.delay_frequency must be non-negative"),
    ({"channel.duplicate": 1.5}, "channel.duplicate must be in [0, 1], got 1.5"),
    ({"channel.delay_amplitude": 0.5, "channel.delay_frequency": 2.0},
     "channel.delay_amplitude * channel.delay_frequency must be below 1"),
    ({"channel.forward.loss": 1.0}, "channel.forward.loss must be in [0, 1)"),
    ({"channel.forward.loss_burst": 0.0}, "channel.forward.loss_burst must be at least 1"),
    ({"channel.forward.duplicate": -0.1}, "channel.forward.duplicate must be in [0, 1]"),
    ({"channel.forward.delay_amplitude": -2.0, "channel.forward.delay_frequency": 0.5},
     "channel.forward.delay_amplitude * channel.forward.delay_frequency must be below 1"),
    ({"channel.forward.delay": -1.0}, "channel.forward.delay must be non-negative"),
    ({"local.max_age": -1.0}, "local.max_age must be non-negative"),
    ({"local.cascade_stages": 0}, "local.cascade_stages must be at least 1, got 0"),
    ({"local.methods": []}, "local.methods must name at least one method"),
    ({"local.plugins": ["no.such.module"]}, "cannot import 'no.such.module'"),
    ({"local.methods": ["proposd"]}, "unknown method 'proposd' in local.methods (known: "
                                     "proposed, "),
    ({"local.methods": ["proposd"]}, "did you mean 'proposed'?"),
    ({"local.methods": ["hgp", "hgp"]}, "local.methods lists a method twice"),
    ({"sim.q0": [0.1, 0.1, 0.1]}, "sim.q0 and sim.qd0 must have one entry per joint"),
    ({"reference.kind": "sines", "reference.offset": [0.0, 0.0],
      "reference.amplitude": [0.1], "reference.omega": [1.0, 1.0],
      "reference.phase": [0.0, 0.0]}, "reference.offset, amplitude, omega and phase need one"),
    ({"nominal.mass_scale": 0.0}, "nominal.mass_scale and nominal.body_mass_scale must be"),
    ({"nominal.body_mass_scale": {"link_b": -1.0}}, "nominal.body_mass_scale must be positive"),
    ({"nominal.m_a": 0.0}, "nominal.m_a must be positive"),
    ({"nominal.m_b": -1.0}, "nominal.m_b must be positive"),
    ({"nominal.l_a": 0.0}, "nominal.l_a must be positive"),
    ({"nominal.l_b": 0.0}, "nominal.l_b must be positive"),
    ({"smdo.k": 0.0}, "smdo.k must be positive"),
    ({"disturbance.amplitude": -0.1}, "disturbance.amplitude must be non-negative"),
    ({"metrics.diverge_threshold": 0.0}, "metrics.diverge_threshold must be positive"),
    ({"log.every": 0}, "log.every must be at least 1"),
    ({"sim.T": 1e7}, "sim.T / sim.dt is 1e+10 steps (1e+07 s at 0.001 s); a run has at most "
                     "1e+09 steps"),
    ({"sim.dt": 1e-300}, "sim.T / sim.dt is 1e+302 steps"),
    ({"sim.T": 1e-300}, "sim.T (1e-300 s) must be at least one step, sim.dt (0.001 s)"),
    ({"sim.seed": 2**63}, "sim.seed must be below 2**63, got 9223372036854775808"),
    ({"channel.rate": 1000.5}, "channel.rate (1000.5 /s) is above one packet per step: at most "
                               "1/sim.dt = 1000 /s"),
    ({"channel.rate": 300.0}, "channel.rate (300 /s) is one packet every 3.333 steps; the link "
                              "sends every n-th step, so it must be 1/(n sim.dt), e.g. 250 or "
                              "333.3333333 /s"),
    ({"channel.rate": 0.005}, "channel.rate (0.005 /s) sends one packet in the whole run; it "
                              "must be at least 1/sim.T = 0.01 /s"),
    ({"channel.forward.rate": 5000.0}, "channel.forward.rate (5000 /s) is above one packet"),
    ({"channel.jitter": 100.0}, "channel.jitter (100 s) must be shorter than sim.T (100 s)"),
    ({"channel.forward.delay_amplitude": -200.0},
     "channel.forward.delay_amplitude (200 s) must be shorter than sim.T (100 s)"),
    ({"channel.forward.delay": 100.0}, "channel.forward.delay (100.0 s) must be shorter than "
                                       "sim.T (100.0 s)"),
    ({"local.methods": ["cascade"], "local.cascade_stages": 2001},
     "local.cascade_stages (2001) must be at most channel.delay / sim.dt = 2000"),
    ({"local.plugins": ["os..path"]}, "local.plugins: 'os..path' is not a module name"),
    ({"robot.mjcf": "no_such_arm.xml"}, "robot.mjcf 'no_such_arm.xml' not found: looked for "),
]


@pytest.mark.parametrize(("overrides", "message"), RULES,
                         ids=[",".join(o) + f"-{i}" for i, (o, _) in enumerate(RULES)])
def test_each_validation_rule_is_a_one_line_error(overrides, message):
    with pytest.raises(ConfigError, match=re.escape(message)) as e:
        apply_overrides(Config(), overrides)
    assert "\n" not in str(e.value)


def test_the_defaults_and_the_edges_of_each_rule_are_valid():
    apply_overrides(Config(), {})
    edges = {"sim.seed": 2**63 - 1, "channel.rate": 1000.0, "channel.jitter": 99.999,
             "local.cascade_stages": 2000, "sim.T": 1e6, "channel.delay": 0.0,
             "channel.loss": 0.0, "channel.loss_burst": 1.0,
             "channel.duplicate": 1.0, "channel.delay_amplitude": 0.1,
             "channel.delay_frequency": 9.0, "local.max_age": 0.0,
             "disturbance.amplitude": 0.0, "log.every": 1, "channel.forward.delay": 0.0}
    for key, value in edges.items():
        cfg = apply_overrides(Config(), {key: value})
        *tables, name = key.split(".")
        node = cfg
        for t in tables:
            node = getattr(node, t)
        assert getattr(node, name) == value, key
    # a packet link delivers at the first step after arrival: any delay is fine there
    cfg = apply_overrides(Config(), {"channel.delay": 1.0005, "channel.jitter": 0.01})
    assert not cfg.channel.is_constant and cfg.channel.delay == 1.0005


def test_the_edges_of_the_rules_between_keys_are_valid():
    # a cascade of one stage per step of the delay; a rate of one packet per run or per step
    cfg = apply_overrides(Config(), {"local.methods": ["cascade"], "local.cascade_stages": 2000})
    assert cfg.local.cascade_stages == cfg.delay_steps == 2000
    for rate, period in ((0.01, 100_000), (1000.0, 1), (250.0, 4), (1000 / 3, 3), (0.0, 0)):
        cfg = apply_overrides(Config(), {"channel.rate": rate})
        assert cfg.channel.period(cfg.sim.dt) == period, rate


def test_overrides_leave_the_original_untouched():
    base = Config()
    cfg = apply_overrides(base, {"channel.delay": 0.5, "local.methods": "proposed,hgp"})
    assert base.channel.delay == 2.0 and cfg.channel.delay == 0.5
    assert cfg.local.methods == ["proposed", "hgp"]


def test_to_dict_is_dataclasses_asdict_and_shares_nothing():
    """``Config.to_dict`` (its own walk, for speed) is ``asdict``'s dict on every preset, and
    changing it changes no config."""
    import dataclasses

    from telerecon.config import list_presets, load_scenario

    for name, _ in list_presets():
        cfg = load_scenario(name).config
        data = cfg.to_dict()
        assert data == dataclasses.asdict(cfg), name
        data["sim"]["q0"].append(9.0)
        data["nominal"]["body_mass_scale"]["x"] = 2.0
        data["channel"]["forward"]["delay"] = 7.0
        assert cfg.to_dict() == dataclasses.asdict(cfg) != data, name


TYPES = [
    ({"sim.T": "long"}, "sim.T must be a number, got 'long'"),
    ({"sim.T": True}, "sim.T must be a number"),
    ({"sim.T": float("inf")}, "sim.T must be finite"),
    ({"sim.seed": 1.5}, "sim.seed must be an integer, got 1.5"),
    ({"sim.seed": True}, "sim.seed must be an integer"),
    ({"channel.reorder": 1}, "channel.reorder must be true or false, got 1"),
    ({"robot.mjcf": 3}, "robot.mjcf must be a string"),
    ({"smdo.variant": "scaled"}, "smdo.variant must be 'printed' or 'k_scaled', got 'scaled'"),
    ({"smdo.variant": "k_scale"}, "did you mean 'k_scaled'?"),
    ({"controller.kp": "stiff"}, "controller.kp must be a number or a list of numbers"),
    ({"nominal.body_mass_scale": 2.0}, "nominal.body_mass_scale must be a table"),
    ({"sim.q0": 0.1}, "sim.q0 must be a list, got 0.1"),
    ({"sim.q0": [0.1, "x"]}, "sim.q0[1] must be a number, got 'x'"),
]


@pytest.mark.parametrize(("overrides", "message"), TYPES, ids=[m for _, m in TYPES])
def test_values_are_checked_against_the_field_types(overrides, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        apply_overrides(Config(), overrides)


def test_per_joint_gains_take_a_number_or_a_list():
    assert apply_overrides(Config(), {"controller.kp": 40}).controller.kp == 40.0
    assert apply_overrides(Config(), {"controller.kp": [40, 50]}).controller.kp == [40.0, 50.0]


def test_set_values_parse_as_toml_else_as_a_bare_word():
    assert parse_set(["channel.delay=1", "sim.T=2.5", "channel.reorder=false",
                      "sim.q0=[0.1, 0.2]", "smdo.variant=k_scaled", " local.Kp = 3 ",
                      "robot.mjcf=\"arm7.xml\"", "local.methods=proposed,hgp",
                      "nominal.body_mass_scale={forearm = 0.5}", "x.y=a=b"]) == {
        "channel.delay": 1, "sim.T": 2.5, "channel.reorder": False, "sim.q0": [0.1, 0.2],
        "smdo.variant": "k_scaled", "local.Kp": 3, "robot.mjcf": "arm7.xml",
        "local.methods": "proposed,hgp", "nominal.body_mass_scale": {"forearm": 0.5},
        "x.y": "a=b"}
    assert parse_value("  abc ") == "abc"
    assert parse_value("1e-3") == 0.001
    assert parse_set(["a=1", "a=2"]) == {"a": 2}  # the last one wins


@pytest.mark.parametrize("item", ["sim.T", "=1", " =1", ""])
def test_set_needs_key_equals_value(item):
    with pytest.raises(ConfigError, match=re.escape(f"--set expects KEY=VALUE, got {item!r}")):
        parse_set([item])


@pytest.mark.parametrize(("key", "hint"), [("channel.dealy", "channel.delay"),
                                           ("sim.gravty", "sim.gravity"),
                                           ("smdo.lamda1", "smdo.lambda1"),
                                           ("local.method", "local.methods")])
def test_unknown_keys_suggest_the_nearest(key, hint):
    with pytest.raises(ConfigError, match=re.escape(
            f"unknown config key '{key}'; did you mean '{hint}'?")):
        apply_overrides(Config(), {key: 1})


def test_a_far_unknown_key_has_no_suggestion():
    with pytest.raises(ConfigError) as e:
        apply_overrides(Config(), {"zzzzzz": 1})
    assert str(e.value) == "unknown config key 'zzzzzz'"


def test_valid_keys_are_every_leaf_of_the_config():
    keys = valid_keys()
    assert len(keys) == len(set(keys))

    def leaves(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict) and k != "body_mass_scale":
                yield from leaves(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}"

    assert set(keys) == set(leaves(Config().to_dict()))
    for key in keys:  # and each one round-trips through apply_overrides
        cfg = apply_overrides(Config(), {})
        data = cfg.to_dict()
        for part in key.split("."):
            data = data[part]
        assert apply_overrides(cfg, {key: data}).to_dict() == cfg.to_dict(), key


def _toml(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_cases_expand_to_the_cartesian_product(tmp_path):
    sc = load_scenario(_toml(tmp_path, '[sim]\nT = 5.0\n[cases]\n"channel.delay" = [0.5, 1.0]\n'
                                       '"local.Kp" = [1.0, 2.0, 3.0]\n'))
    cases = sc.expand()
    assert [c[0] for c in cases][:2] == ["channel.delay=0.5,local.Kp=1.0",
                                         "channel.delay=0.5,local.Kp=2.0"]
    assert len(cases) == 6
    assert [(c[2].channel.delay, c[2].local.Kp) for c in cases] == [
        (d, k) for d in (0.5, 1.0) for k in (1.0, 2.0, 3.0)]
    assert all(c[1] == {"channel.delay": c[2].channel.delay, "local.Kp": c[2].local.Kp}
               for c in cases)
    assert sc.config.channel.delay == 2.0  # the base keeps its own value
    assert load_scenario(_toml(tmp_path, "[sim]\nT = 5.0\n")).expand() == [
        ("", {}, load_scenario(_toml(tmp_path, "[sim]\nT = 5.0\n")).config)]


def test_an_override_of_a_swept_key_pins_it():
    sc = load_scenario("delays", {"channel.delay": 0.5})
    assert sc.cases == {} and sc.config.channel.delay == 0.5
    assert len(load_scenario("delays").expand()) == 3


def test_bad_cases_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=re.escape("did you mean 'channel.delay'")):
        load_scenario(_toml(tmp_path, '[cases]\n"channel.dely" = [1.0]\n'))
    with pytest.raises(ConfigError, match=re.escape("[cases] 'channel.delay' must be a "
                                                    "non-empty list")):
        load_scenario(_toml(tmp_path, '[cases]\n"channel.delay" = []\n'))
    with pytest.raises(ConfigError, match="must be a non-empty list"):
        load_scenario(_toml(tmp_path, '[cases]\n"channel.delay" = 1.0\n'))
    with pytest.raises(ConfigError, match=re.escape("[scenario] and [cases] must be tables")):
        load_scenario(_toml(tmp_path, 'cases = 3\n'))
    # every case is checked up front, unless a sweep asks to get the bad ones as rows
    bad = _toml(tmp_path, '[cases]\n"channel.delay" = [1.0, -1.0]\n')
    with pytest.raises(ConfigError, match="channel.delay must be non-negative"):
        load_scenario(bad)
    assert load_scenario(bad, validate_cases=False).cases == {"channel.delay": [1.0, -1.0]}


def test_toml_files_report_where_the_problem_is(tmp_path):
    path = _toml(tmp_path, "[chanel]\ndelay = 1.0\n")
    with pytest.raises(ConfigError, match=re.escape(f"{path}: unknown section [chanel]; "
                                                    "did you mean 'channel'?")):
        load_scenario(path)
    with pytest.raises(ConfigError, match=re.escape("[sim] must be a table")):
        load_scenario(_toml(tmp_path, "sim = 3\n"))
    with pytest.raises(ConfigError, match=re.escape("[channel.forward] must be a table")):
        load_scenario(_toml(tmp_path, "[channel]\nforward = 1.0\n"))
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_scenario(_toml(tmp_path, "[sim\n"))
    with pytest.raises(ConfigError, match="config file not found"):
        load_scenario(str(tmp_path / "missing.toml"))
    with pytest.raises(ConfigError, match=re.escape("unknown scenario 'compar' (see 'telerecon "
                                                    "list'); did you mean 'compare'?")):
        load_scenario("compar")
