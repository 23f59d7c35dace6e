"""Every bad input of issue #14 (section 3, config side): exit status 2, one stderr line that
says what is wrong, no traceback, nothing left behind; and the echoed values cut short.

All run ``telerecon.cli.main`` in process; a 100 000-character argument through a real
exec is in tests/test_cli.py's shell test.  The viewer's and the sweep's bad inputs are in
their own tests.
"""

import json
import shutil
from importlib.metadata import version
from importlib.resources import files

import pytest

from telerecon.config import ECHO_MAX, MAX_STEPS, cut, shown

HUGE = "x" * 100_000
#: an error line's longest expected length: a message plus one cut value or two
LONGEST = 400


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    """An empty current directory, and no remote cache from the environment."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("TELERECON_CACHE", raising=False)
    return tmp_path


def _one_line(out, *needles):
    """The contract: status 2, one ``telerecon: error:`` line, nothing on stdout."""
    assert out.returncode == 2, (out.returncode, out.stderr[-500:])
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr[-2000:]
    assert lines[0].startswith("telerecon: error: "), lines[0]
    assert "Traceback" not in out.stderr
    assert out.stdout == ""
    assert len(lines[0]) <= LONGEST, f"{len(lines[0])} chars: {lines[0][:300]}"
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _bad(cli, cwd, *args):
    """Run ``telerecon ARGS`` in ``cwd``; nothing may be left behind there."""
    before = sorted(p.name for p in cwd.iterdir())
    out = cli(*args)
    assert sorted(p.name for p in cwd.iterdir()) == before
    return out


# ---------------------------------------------------------------------------------------
# files and names


def test_a_toml_file_that_is_not_utf8_says_so_and_where(cli, cwd):
    (cwd / "latin1.toml").write_bytes(b"[sim]\nT = 2.0\n# caf\xe9 au lait\n")
    line = _one_line(_bad(cli, cwd, "run", "latin1.toml", "--headless"),
                     "latin1.toml is not UTF-8", "byte 0xe9 at byte offset 19", "line 3")
    assert "UnicodeDecodeError" not in line


def test_a_utf16_toml_file_is_not_utf8(cli, cwd):
    """In process (it started one before): the shell's view of a bad input, status 2 and
    one line without a traceback, is test_cli's and the 100 000-character name's below."""
    (cwd / "bin.toml").write_bytes(b"\xff\xfe[\x00s\x00i\x00m\x00]\x00")  # UTF-16
    out = cli("run", "bin.toml", "--headless")
    _one_line(out, "bin.toml is not UTF-8", "byte 0xff at byte offset 0")
    assert sorted(p.name for p in cwd.iterdir()) == ["bin.toml"]


def test_an_extended_file_that_is_not_utf8_is_named(cli, cwd):
    (cwd / "base.toml").write_bytes(b"[sim]\nT = \xc3\x28\n")  # an invalid 2-byte sequence
    (cwd / "top.toml").write_text('[scenario]\nextend = "base.toml"\n')
    _one_line(_bad(cli, cwd, "run", "top.toml", "--headless"), "base.toml is not UTF-8",
              "byte offset 10")


def test_a_utf8_byte_order_mark_is_accepted(cli, cwd):
    (cwd / "bom.toml").write_bytes(b"\xef\xbb\xbf[sim]\nT = 0.5\n[channel]\ndelay = 0.1\n")
    out = cli("run", "bom.toml", "--headless", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["config"]["sim"]["T"] == 0.5


def test_a_100000_character_scenario_name_is_one_short_line(cli, cwd):
    line = _one_line(_bad(cli, cwd, "run", HUGE, "--headless"), "unknown scenario 'xxx",
                     "(100002 chars)", "(see 'telerecon list')")
    assert HUGE not in line


@pytest.mark.parametrize("name", [HUGE + ".toml", "a/" + HUGE, "d/" * 3000 + "x.toml"])
def test_a_path_the_os_cannot_look_up_is_not_found(cli, cwd, name):
    # too long a component, or too long a path: the OS refuses the lookup itself
    _one_line(_bad(cli, cwd, "run", name, "--headless"), "config file not found: ...",
              "chars)")


def test_a_name_with_a_nul_byte_is_an_unknown_scenario(cli, cwd):
    _one_line(_bad(cli, cwd, "run", "ide\x00al", "--headless"), "unknown scenario 'ide\\x00al'")


@pytest.mark.parametrize("make", ["plain", "dot_toml", "dot", "preset_dir"])
def test_a_directory_is_said_to_be_one(cli, cwd, make):
    if make == "plain":
        (cwd / "runs").mkdir()
        name = "runs"
    elif make == "dot_toml":
        (cwd / "s.toml").mkdir()
        name = "s.toml"
    elif make == "dot":
        name = "."
    else:
        name = str(files("telerecon.scenarios.presets"))
    _one_line(_bad(cli, cwd, "run", name, "--headless"), "is a directory, not a TOML file")


def test_a_preset_name_wins_over_a_directory_of_that_name(cli, cwd):
    (cwd / "ideal").mkdir()  # e.g. a folder of results named after the preset
    out = cli("run", "ideal", "--headless", "--json", "--set", "sim.T=0.5",
              "--set", "channel.delay=0.1")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["scenario"] == "ideal"


def test_a_preset_name_cannot_climb_out_of_the_presets(cli, cwd):
    # "../paper_fig8" (a script beside presets/) is not a preset; as a path it names no TOML file
    _one_line(_bad(cli, cwd, "run", "../paper_fig8", "--headless"), "config file not found")


# ---------------------------------------------------------------------------------------
# values


def test_a_100kb_invalid_value_is_cut_with_its_length(cli, cwd):
    line = _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set",
                          f"controller.kp={HUGE}"),
                     "controller.kp must be a number or a list of numbers, got 'xxx",
                     "... (100002 chars)")
    assert HUGE not in line


def test_a_100kb_unknown_key_and_method_are_cut(cli, cwd):
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", f"{HUGE}=1"),
              "unknown config key 'xxx", "(100000 chars)")
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set",
                   f"local.methods=proposed,{HUGE}"),
              "unknown method 'xxx", "(100000 chars)' in local.methods")


def test_a_100kb_malformed_set_is_cut(cli, cwd):
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", HUGE),
              "--set expects KEY=VALUE, got 'xxx", "(100002 chars)")


def test_a_100kb_argparse_value_is_cut(cli, cwd):
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--chunk", HUGE),
              "argument --chunk: invalid int value: 'xxx", "(100002 chars)")


def test_a_value_with_newlines_stays_on_one_line(cli, cwd):
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set",
                   'smdo.variant="a\\nb\\u2028c"'), r"got 'a\nb\u2028c'")
    _one_line(_bad(cli, cwd, "run", "line\nbreak", "--headless"), r"'line\nbreak'")


def test_a_value_nested_too_deeply_is_one_line(cli, cwd):
    deep = "[" * 5000 + "]" * 5000
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", f"sim.q0={deep}"),
              "nested too deeply")


def test_cut_keeps_short_text_and_marks_long_text():
    assert cut("short") == "short"
    assert shown("short") == "'short'"
    long = cut("a" * 1000)
    assert long.startswith("a" * (ECHO_MAX - 20) + "...") and long.endswith("(1000 chars)")
    assert len(long) < ECHO_MAX + 20
    tail = cut("/d" * 500 + "/file.toml", tail=True)
    assert tail.startswith("...") and tail.endswith("/file.toml (1010 chars)")
    assert cut("x" * ECHO_MAX) == "x" * ECHO_MAX  # the limit itself is not cut
    assert "\n" not in cut("a\nb") and "\u2028" not in shown("a\u2028b")


# ---------------------------------------------------------------------------------------
# the horizon


@pytest.mark.parametrize(("sets", "needle"), [
    (["sim.T=1e7"], "sim.T / sim.dt is 1e+10 steps (1e+07 s at 0.001 s); a run has at most "
                    "1e+09 steps"),
    (["sim.T=1e300", "sim.dt=1e-300"], "is inf steps"),
    (["sim.dt=1e-300"], "is 1e+302 steps"),
    (["sim.T=nan"], "sim.T must be finite, got nan"),
    (["sim.T=-inf"], "sim.T must be finite"),
    (["sim.T=-3"], "sim.T must be positive"),
    (["sim.T=1e-300"], "sim.T (1e-300 s) must be at least one step"),
])
def test_the_horizon_is_bounded_before_anything_is_allocated(cli, cwd, sets, needle):
    args = [a for s in sets for a in ("--set", s)]
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", *args), needle)


def test_the_longest_horizon_allowed_is_max_steps():
    from telerecon.config import Config, apply_overrides

    cfg = apply_overrides(Config(), {"sim.T": MAX_STEPS * 0.001})
    assert cfg.steps == MAX_STEPS  # allowed, and nothing is allocated by building it
    with pytest.raises(Exception, match="a run has at most"):
        apply_overrides(Config(), {"sim.T": (MAX_STEPS + 1) * 0.001})


# ---------------------------------------------------------------------------------------
# the link's packet rate


@pytest.mark.parametrize(("rate", "needle"), [
    ("5000", "channel.rate (5000 /s) is above one packet per step: at most 1/sim.dt = 1000 /s"),
    ("300", "channel.rate (300 /s) is one packet every 3.333 steps"),
    ("0.01", "channel.rate (0.01 /s) sends one packet in the whole run; it must be at least "
             "1/sim.T = 0.5 /s"),
    ("5e-324", "sends one packet in the whole run"),
    ("-1", "channel.jitter, channel.rate and channel.delay_frequency must be non-negative"),
])
def test_a_rate_the_link_cannot_send_is_refused(cli, cwd, rate, needle):
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", "sim.T=2", "--set",
                   "channel.delay=0.5", "--set", f"channel.rate={rate}"), needle)


def test_the_forward_link_rate_is_checked_too(cli, cwd):
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", "sim.T=2", "--set",
                   "channel.delay=0.5", "--set", "channel.forward.rate=2000"),
              "channel.forward.rate (2000 /s) is above one packet per step")


def test_the_suggested_rates_are_accepted(cli, cwd):
    out = cli("run", "ideal", "--headless", "--set", "sim.T=2", "--set", "channel.delay=0.5",
              "--set", "channel.rate=300")
    suggested = out.stderr.split("e.g. ")[1].split(" /s")[0].split(" or ")
    for rate in suggested:  # each one is a whole number of steps per packet
        ok = cli("run", "ideal", "--headless", "--json", "--set", "sim.T=2", "--set",
                 "channel.delay=0.5", "--set", f"channel.rate={rate}")
        assert ok.returncode == 0, ok.stderr
        link = json.loads(ok.stdout)["metrics"]["link"]
        per = {"250": 4, "333.3333333": 3}[rate]
        assert link["sent"] == -(-2000 // per)  # a packet at every per-th step from step 0


def test_rate_zero_is_one_sample_per_step_as_keys_says(cli, cwd):
    """0 is the default: every step's sample, over the exact constant-delay path."""
    from telerecon.config import describe_keys

    meaning = {k.key: k.meaning for k in describe_keys()}["channel.rate"]
    assert "0 = one per step" in meaning and "1/sim.dt" in meaning
    base = ["run", "ideal", "--headless", "--json", "--set", "sim.T=2", "--set",
            "channel.delay=0.5", "--set", "sim.gravity=0"]
    zero = json.loads(cli(*base, "--set", "channel.rate=0").stdout)["metrics"]
    default = json.loads(cli(*base).stdout)["metrics"]
    every = json.loads(cli(*base, "--set", "channel.rate=1000").stdout)["metrics"]
    assert zero == default
    assert every["link"]["sent"] == 2000  # one packet per step over the packet link
    assert every["proposed"]["ise_q"] == pytest.approx(default["proposed"]["ise_q"], rel=1e-9)


# ---------------------------------------------------------------------------------------
# robot.mjcf: relative to the file that names it


def _arm(folder, name="arm.xml"):
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(str(files("telerecon.assets").joinpath("two_link_arm.xml")), folder / name)
    return folder / name


SHORT = '[sim]\nT = 0.5\n[channel]\ndelay = 0.1\n[local]\nmethods = ["proposed"]\n'


def test_a_relative_mjcf_in_a_toml_is_taken_from_the_tomls_folder(cli, cwd):
    arm = _arm(cwd / "robots")
    (cwd / "robots" / "s.toml").write_text(SHORT + '[robot]\nmjcf = "arm.xml"\n')
    (cwd / "elsewhere").mkdir()
    _arm(cwd / "elsewhere", "arm.xml").write_text("<mujoco><broken")  # the cwd's, not used
    (cwd / "arm.xml").write_text("<mujoco><broken")
    out = cli("run", "robots/s.toml", "--headless", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["config"]["robot"]["mjcf"] == str(arm.absolute())


def test_a_relative_mjcf_in_an_extended_toml_is_taken_from_its_own_folder(cli, cwd):
    arm = _arm(cwd / "base")
    (cwd / "base" / "b.toml").write_text(SHORT + '[robot]\nmjcf = "arm.xml"\n')
    (cwd / "top").mkdir()
    (cwd / "top" / "t.toml").write_text('[scenario]\nextend = "../base/b.toml"\n')
    out = cli("run", str(cwd / "top" / "t.toml"), "--headless", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["config"]["robot"]["mjcf"] == str(arm.absolute())


def test_relative_mjcfs_in_cases_are_taken_from_the_tomls_folder(cli, cwd):
    a, b = _arm(cwd / "robots", "a.xml"), _arm(cwd / "robots", "b.xml")
    (cwd / "robots" / "s.toml").write_text(SHORT + '[cases]\n"robot.mjcf" = ["a.xml", "b.xml", '
                                           '"two_link_arm.xml"]\n')
    out = cli("run", "robots/s.toml", "--headless", "--json")
    assert out.returncode == 0, out.stderr
    used = [c["config"]["robot"]["mjcf"] for c in json.loads(out.stdout)["cases"]]
    assert used == [str(a.absolute()), str(b.absolute()), "two_link_arm.xml"]


def test_a_missing_mjcf_in_a_toml_says_where_it_looked(cli, cwd):
    (cwd / "robots").mkdir()
    (cwd / "arm.xml").write_text("<mujoco/>")  # in the cwd: not where a TOML's path points
    (cwd / "robots" / "s.toml").write_text(SHORT + '[robot]\nmjcf = "arm.xml"\n')
    line = _one_line(_bad(cli, cwd, "run", "robots/s.toml", "--headless"),
                     "robots/s.toml: robot.mjcf 'arm.xml' not found: looked for "
                     f"{cwd / 'robots' / 'arm.xml'} and among the bundled assets (")
    assert "two_link_arm.xml" in line and "arm7.xml" in line


def test_a_relative_mjcf_in_set_is_taken_from_the_cwd(cli, cwd):
    arm = _arm(cwd / "robots")
    args = ["run", "ideal", "--headless", "--json", "--set", "sim.T=0.5", "--set",
            "channel.delay=0.1", "--set", "local.methods=proposed"]
    out = cli(*args, "--set", "robot.mjcf=robots/arm.xml")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["config"]["robot"]["mjcf"] == str(arm.absolute())
    # a bundled name stays a name
    out = cli(*args, "--set", "robot.mjcf=two_link_arm.xml")
    assert json.loads(out.stdout)["config"]["robot"]["mjcf"] == "two_link_arm.xml"
    line = _one_line(_bad(cli, cwd, *args, "--set", "robot.mjcf=arm.xml"),
                     f"robot.mjcf 'arm.xml' not found: looked for {cwd / 'arm.xml'} and among "
                     "the bundled assets")
    assert "robots" not in line
    _one_line(_bad(cli, cwd, *args, "--set", "robot.mjcf=robots"), "robot.mjcf 'robots' is a "
              "directory: looked for")
    _one_line(_bad(cli, cwd, *args, "--set", f"robot.mjcf={HUGE}"), "robot.mjcf 'xxx",
              "(100002 chars) not found")


# ---------------------------------------------------------------------------------------
# other bounds a random value reaches


@pytest.mark.parametrize(("sets", "needle"), [
    (["channel.jitter=1e300"], "channel.jitter (1e+300 s) must be shorter than sim.T (2 s)"),
    (["channel.delay_amplitude=-5"], "channel.delay_amplitude (5 s) must be shorter than"),
    (["channel.forward.delay=2"], "channel.forward.delay (2.0 s) must be shorter than sim.T"),
    (["sim.seed=9223372036854775808"], "sim.seed must be below 2**63"),
    (["local.methods=cascade", "local.cascade_stages=1000000000000"],
     "local.cascade_stages (1000000000000) must be at most channel.delay / sim.dt = 500"),
    (["local.plugins=[\".x\"]"], "local.plugins: '.x' is not a module name"),
    (["local.plugins=[\"no_such_plugin_module\"]"],
     "local.plugins: cannot import 'no_such_plugin_module' (No module named"),
    (["controller.kp=1" + "0" * 400], "controller.kp must be a number or a list of numbers"),
    (["disturbance.amplitude=1" + "0" * 400], "disturbance.amplitude must be finite, got inf"),
])
def test_values_beyond_what_a_run_can_hold_are_refused(cli, cwd, sets, needle):
    args = [a for s in sets for a in ("--set", s)]
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", "sim.T=2", "--set",
                   "channel.delay=0.5", *args), needle)


def test_a_huge_max_age_allocates_no_more_than_the_run(cli, cwd):
    """local.max_age beyond the run is the whole run: the buffers are not 1e300 s long."""
    base = ["run", "ideal", "--headless", "--json", "--set", "sim.T=2", "--set",
            "channel.delay=0.5", "--set", "channel.jitter=0.01"]
    huge = cli(*base, "--set", "local.max_age=1e300")
    run = cli(*base, "--set", "local.max_age=2")
    assert huge.returncode == 0 and run.returncode == 0, huge.stderr
    assert json.loads(huge.stdout)["metrics"] == json.loads(run.stdout)["metrics"]


# ---------------------------------------------------------------------------------------
# --version and keys


def test_version_is_the_packages(cli):
    out = cli("--version")
    assert out.returncode == 0 and out.stderr == ""
    assert out.stdout.strip() == f"telerecon {version('telerecon')}"


def test_help_returns_from_main(cli):
    out = cli("--help")
    assert out.returncode == 0 and "usage: telerecon" in out.stdout
    assert cli("run", "--help").returncode == 0


# --version and keys import nothing heavy: tests/test_imports.py's
# test_listing_commands_import_nothing_heavy (every import, by -X importtime)


def test_keys_shows_each_keys_type_default_and_meaning(cli):
    from telerecon.config import Config, apply_overrides, describe_keys, parse_value, valid_keys

    out = cli("keys")
    assert out.returncode == 0
    lines = out.stdout.splitlines()
    assert lines[0].split() == ["KEY", "TYPE", "DEFAULT", "MEANING"]
    infos = describe_keys()
    assert [k.key for k in infos] == valid_keys() == [ln.split()[0] for ln in lines[1:]]
    col = lines[0].index("MEANING")  # aligned: every meaning starts in the same column
    for info, line in zip(infos, lines[1:], strict=True):
        assert info.type and info.meaning, info.key
        assert line[col:] == info.meaning and line[col - 2:col] == "  ", info.key
        assert info.default in line
        # the printed default is the default: --set KEY=DEFAULT changes nothing
        assert apply_overrides(Config(), {info.key: parse_value(info.default)}) == Config(), \
            info.key
    types = {k.key: k.type for k in infos}
    assert types["sim.T"] == "number" and types["sim.seed"] == "integer"
    assert types["smdo.variant"] == "'printed'|'k_scaled'"
    assert types["controller.kp"] == "number or list"
    assert types["local.methods"] == "list of strings"
    assert types["nominal.body_mass_scale"] == "table of numbers"
    assert cli("keys", "--names").stdout.split() == valid_keys()


def test_an_unstable_simulation_leaves_no_mujoco_log_and_keeps_stdout_json(cli, cwd):
    """Found by tests/test_properties.py: MuJoCo's own warning handler appended to
    MUJOCO_LOG.TXT in the current directory."""
    out = _bad(cli, cwd, "run", "ideal", "--headless", "--json", "--set", "sim.T=0.2",
               "--set", "channel.delay=0.01", "--set", "sim.gravity=1e9")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["scenario"] == "ideal"  # stdout is the JSON object alone
    assert "telerecon: MuJoCo: Nan, Inf or huge value" in out.stderr
    assert not (cwd / "MUJOCO_LOG.TXT").exists()


# --------------------------------------------------------------- [scenario] keys (issue 25)


@pytest.mark.parametrize("body, needles", [
    ('extends = "ideal"', ["unknown key 'extends' in [scenario]", "did you mean 'extend'?"]),
    ('descriptoin = "mine"', ["unknown key 'descriptoin'", "did you mean 'description'?"]),
    ('name = "x"\nseed = 3', ["unknown key 'seed' in [scenario]", "name, description, extend"]),
    ("name = 3", ["[scenario] name must be a string, got 3"]),
    ("extend = 1", ["[scenario] extend must be a preset name or a TOML path"]),
])
def test_a_misspelt_or_mistyped_scenario_key_is_refused(cli, cwd, body, needles):
    """A misspelt ``extend`` used to run the file without its base, silently."""
    f = cwd / "mine.toml"
    f.write_text(f"[scenario]\n{body}\n[sim]\nT = 3.0\n")
    _one_line(_bad(cli, cwd, "run", "mine.toml", "--headless"), "mine.toml", *needles)


def test_a_misspelt_scenario_key_in_a_base_file_is_refused_too(cli, cwd):
    (cwd / "base.toml").write_text('[scenario]\nextend = "ideal"\ndescripton = "b"\n')
    (cwd / "top.toml").write_text('[scenario]\nextend = "base.toml"\n')
    _one_line(_bad(cli, cwd, "run", "top.toml", "--headless"), "base.toml",
              "did you mean 'description'?")


@pytest.mark.parametrize("backend", ["analytic", "mujoco"])
def test_a_misspelt_body_is_refused_on_either_backend(cli, cwd, backend):
    """The analytic two-link model ignored a body it does not have (``linka``)."""
    _one_line(_bad(cli, cwd, "run", "ideal", "--headless", "--set", "sim.T=3", "--set",
                   f"nominal.backend={backend}", "--set", "nominal.body_mass_scale={linka=0.8}"),
              "names no body 'linka'", "did you mean 'link_a'?")
