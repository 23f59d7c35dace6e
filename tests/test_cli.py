"""The command line: ``telerecon.cli.main`` in process, and a few real processes for the contract
a shell sees (exit status, one stderr line, no traceback, ``python -m telerecon``)."""

import json
import subprocess
import sys

import pytest

PRESETS = {"ideal", "disturbance", "uncertainty", "uncertainty_disturbance", "delays",
           "compare"}


def telerecon(*args, cwd=None) -> subprocess.Popen:
    """``python -m telerecon ARGS``, a real process, just started."""
    return subprocess.Popen([sys.executable, "-m", "telerecon", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)


def test_list_names_every_paper_preset(cli):
    out = cli("list")
    assert out.returncode == 0
    names = {line.split()[0] for line in out.stdout.splitlines()}
    assert PRESETS <= names


def test_keys_lists_every_documented_key(cli):
    out = cli("keys")
    assert out.returncode == 0
    keys = set(out.stdout.split())
    required = {"sim.T", "sim.dt", "sim.gravity", "sim.seed", "controller.kp", "controller.kd",
                "disturbance.amplitude", "smdo.k", "smdo.variant", "channel.delay",
                "local.methods", "local.Kp", "local.alpha", "local.hgp_theta", "nominal.m_a",
                "nominal.m_b", "nominal.l_a", "nominal.l_b"}
    required |= {f"smdo.lambda{i}" for i in range(1, 6)}
    assert required <= keys


def test_run_json_prints_one_object_with_every_metric(cli):
    out = cli("run", "compare", "--set", "sim.T=4", "--set", "sim.gravity=0", "--json",
              "--headless")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)  # exactly one JSON object, nothing else on stdout
    assert data["scenario"] == "compare"
    assert data["config"]["channel"]["delay"] == 1.0
    assert data["config"]["sim"]["T"] == 4.0
    for m in ("proposed", "no_torque", "hgp"):
        met = data["metrics"][m]
        assert set(met) == {"ise_q", "ise_qd", "peak_q_err", "diverged", "diverged_at"}
        assert met["diverged"] is False and met["ise_q"] > 0
    assert len(data["metrics"]["smdo"]["tau_rel_rmse"]) == 2
    # torque estimation helps at the Table 1 setting
    assert data["metrics"]["proposed"]["ise_q"] < data["metrics"]["no_torque"]["ise_q"]


def test_run_records_only_when_asked(cli, tmp_path, monkeypatch):
    """No viewer flag and no display: the table, nothing recorded, said on stderr (every
    such run used to leave a new 22 MB file).  --spawn without a display saves a new file
    of its own under recordings/, never the demo's, and the next one does not replace it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = cli("run", "ideal", "--set", "sim.T=3")
    assert out.returncode == 0, out.stderr
    assert "proposed" in out.stdout and "ISE q" in out.stdout
    assert "nothing recorded" in out.stderr and "--save" in out.stderr
    assert list(tmp_path.iterdir()) == []
    demo = tmp_path / "recordings" / "ideal.rrd"  # as `make demo` leaves it
    demo.parent.mkdir()
    demo.write_bytes(b"make demo's recording")
    out = cli("run", "ideal", "--set", "sim.T=3", "--spawn")
    assert out.returncode == 0, out.stderr
    assert demo.read_bytes() == b"make demo's recording"
    (new,) = set(demo.parent.glob("ideal-*.rrd"))
    assert "no display for --spawn" in out.stderr and f"recordings/{new.name}" in out.stderr
    assert cli("run", "ideal", "--set", "sim.T=3", "--spawn").returncode == 0
    assert len(set(demo.parent.glob("ideal-*.rrd"))) == 2  # the next run does not replace it


def test_toml_path_runs(cli, tmp_path):
    cfg = tmp_path / "mine.toml"
    cfg.write_text('[scenario]\nname = "mine"\n[sim]\nT = 2.0\ngravity = 0.0\n'
                   '[channel]\ndelay = 0.5\n[local]\nmethods = ["proposed"]\n')
    out = cli("run", str(cfg), "--json", "--headless")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["scenario"] == "mine" and list(data["metrics"]) == ["proposed", "smdo", "link"]


def test_delays_json_has_one_entry_per_case(cli):
    out = cli("run", "delays", "--set", "sim.T=4", "--json", "--headless")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert [c["set"]["channel.delay"] for c in data["cases"]] == [1.0, 2.0, 3.0]


BAD = [
    (["run", "nope"], "unknown scenario 'nope'"),
    (["run", "compar"], "did you mean 'compare'"),
    (["run", "compare", "--set", "channel.dealy=1"], "did you mean 'channel.delay'"),
    (["run", "compare", "--set", "channel.delay=-1"], "channel.delay must be non-negative"),
    (["run", "compare", "--set", "channel.delay=abc"], "channel.delay must be a number"),
    (["run", "compare", "--set", "channel.delay=0.0005"], "multiple of sim.dt"),
    (["run", "compare", "--set", "smdo.variant=other"], "smdo.variant must be"),
    (["run", "compare", "--set", "local.methods=proposed,magic"], "unknown method 'magic'"),
    (["run", "compare", "--set", "sim.T"], "--set expects KEY=VALUE"),
    (["run", "missing.toml"], "config file not found"),
    (["run", "compare", "--save", "out.txt"], "--save expects a .rrd"),
    (["run"], "the following arguments are required"),
    (["frobnicate"], "invalid choice"),
]


def _with_save(args, tmp_path):
    """A run that would write: give it a file in tmp_path, to show nothing is left behind."""
    if args[:1] == ["run"] and "--save" not in args and len(args) > 1:
        return [*args, "--save", str(tmp_path / "x.rrd")]
    return args


@pytest.mark.parametrize(("args", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(cli, args, message, tmp_path):
    out = cli(*_with_save(args, tmp_path))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("telerecon: error: ") and message in lines[0]
    assert out.stdout == ""
    assert not list(tmp_path.iterdir())  # nothing left behind


SHELL = [BAD[0], BAD[2], BAD[-1]]
#: and as they are: a bad flag of each kind of viewer sink (tests/test_viewer_input.py has
#: them in process), and a 100 000-character argument through a real exec's argv
#: (tests/test_bad_input.py has it in process)
SHELL_AS_IS = [
    (["run", "ideal", "--set", "sim.T=3", "--connect", "notaurl"],
     "--connect expects a viewer URL"),
    (["run", "ideal", "--set", "sim.T=3", "--serve", "--web-port", "99999"],
     "--web-port must be a port number"),
    (["run", "ideal", "--set", "sim.T=3", "--save", "/proc/x.rrd"], "--save: cannot write"),
    (["run", "x" * 100_000, "--headless"], "unknown scenario 'xxx"),
]


@pytest.mark.process
def test_the_shell_sees_the_command_line_contract(tmp_path):
    """Real processes, started together: ``python -m telerecon list`` is the command line
    (status 0, nothing on stderr), and bad input is status 2 and one short stderr line
    (the file descriptor's, where the Rerun SDK would write too), no traceback, nothing on
    stdout and nothing left behind (SHELL and SHELL_AS_IS, each in a folder of its own)."""
    started = []
    shell = [(_with_save, *bad) for bad in SHELL]
    shell += [(lambda args, _cwd: args, *bad) for bad in SHELL_AS_IS]
    try:
        started.append((None, telerecon("list")))
        for i, (how, args, message) in enumerate(shell):
            cwd = tmp_path / str(i)
            cwd.mkdir()
            started.append(((args, message, cwd), telerecon(*how(args, cwd), cwd=cwd)))
        done = [(case, *proc.communicate(timeout=600)) for case, proc in started]
        done = [(case, proc.returncode, out, err)
                for (case, out, err), (_, proc) in zip(done, started, strict=True)]
    finally:
        for _, proc in started:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    (_, code, out, err), *bad = done
    assert code == 0 and err == ""
    assert PRESETS <= {line.split()[0] for line in out.splitlines()}
    for (args, message, cwd), code, out, err in bad:
        assert code == 2, (args[:4], err[:500])
        lines = err.strip().splitlines()
        assert len(lines) == 1, (args[:4], err[:2000])
        assert lines[0].startswith("telerecon: error: ") and message in lines[0], lines[0][:500]
        assert len(lines[0]) < 400, lines[0][:500]  # a long value is cut, not echoed whole
        assert "Traceback" not in err and out == "", args[:4]
        assert not list(cwd.rglob("*")), args[:4]


def test_malformed_toml_exits_2(cli, tmp_path):
    files = {"bad.toml": ("[sim\nT = 1\n", "malformed TOML"),
             "wrong.toml": ("[sim]\nT = 'long'\n", "sim.T must be a number"),
             "sec.toml": ("[chanel]\ndelay = 1.0\n", "did you mean 'channel'")}
    for name, (text, message) in files.items():
        (tmp_path / name).write_text(text)
        out = cli("run", str(tmp_path / name))
        assert out.returncode == 2 and out.stdout == "", name
        assert len(out.stderr.strip().splitlines()) == 1 and message in out.stderr, name


def test_pacer_holds_sim_time_to_wall_time():
    from telerecon.api import Pacer

    now = [100.0]
    slept = []

    def sleep(s):
        slept.append(s)
        now[0] += s

    pacer = Pacer(0.001, clock=lambda: now[0], sleep=sleep)
    pacer.wait(100)  # 0.1 s of sim time done instantly: wait 0.1 s
    now[0] += 0.5  # a slow chunk: already behind, no wait
    pacer.wait(200)
    pacer.wait(1000)  # 1.0 s of sim time at wall 0.6 s: wait 0.4 s
    assert slept == pytest.approx([0.1, 0.4])


def test_serve_on_a_busy_port_is_a_clear_error(cli):
    import socket

    # in process: were the port check broken, the run would start the Rerun server, a
    # process, which conftest's guard fails in a test that is not marked process
    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        port = s.getsockname()[1]
        out = cli("run", "compare", "--set", "sim.T=2", "--serve", "--web-port", str(port))
    assert out.returncode == 2
    assert f"port {port} is not free" in out.stderr and "Traceback" not in out.stderr


def test_the_finder_that_spares_pandas_hides_it_only_while_pyarrow_asks():
    """The command line's own process asks pyarrow's pandas question with pandas hidden
    (tests/test_imports.py: a saved run imports no pandas); before pyarrow's import, a
    plug-in's ``import pandas`` is found as usual, and pyarrow's import is handed on."""
    from telerecon.cli import _ArrowAsksNoPandas

    finder = _ArrowAsksNoPandas()
    assert finder.find_spec("pandas") is None  # left to the other finders
    finder.asking = True  # as while pyarrow asks
    with pytest.raises(ModuleNotFoundError, match="pandas hidden"):
        finder.find_spec("pandas")
    assert finder.find_spec("numpy") is None
