"""Bad viewer flags: one line on stderr, status 2, before anything runs, and nothing left behind.

In process; a bad flag of each kind of sink as the shell sees it is in tests/test_cli.py's
shell test."""

import socket

import pytest

from telerecon import sinks

RUN = ("run", "ideal", "--set", "sim.T=3")
LONG = "a" * 300


def tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def one_line_error(out, *words):
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and lines[0].startswith("telerecon: error: "), out.stderr
    assert "Traceback" not in out.stderr
    assert out.stdout == ""  # failed up front: no table, so nothing ran
    for w in words:
        assert w in lines[0], lines[0]
    assert len(lines[0]) < 400  # a long value is cut, not echoed whole


@pytest.fixture
def closed_port():
    """A port nothing listens on: bound here, so no one else takes it, but not listening."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        yield s.getsockname()[1]


@pytest.fixture
def silent_port():
    """A port that accepts connections (the kernel's backlog) but never says a word."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        yield s.getsockname()[1]


@pytest.mark.parametrize("url, words", [
    ("notaurl", ["--connect expects a viewer URL", "notaurl"]),
    ("http://127.0.0.1:9876/proxy", ["--connect expects"]),
    ("rerun+http://127.0.0.1:9876/", ["--connect expects"]),
    ("rerun+http://127.0.0.1:99999/proxy", ["--connect expects"]),
    ("rerun+http:///proxy", ["--connect expects"]),
    ("rerun+http://x/" + "p" * 100_000, ["--connect expects", "chars)"]),
])
def test_connect_url_that_is_not_a_viewer_url(cli, url, words):
    one_line_error(cli(*RUN, "--connect", url), *words)


def test_connect_to_a_port_nobody_listens_on(cli, closed_port):
    url = f"rerun+http://127.0.0.1:{closed_port}/proxy"
    one_line_error(cli(*RUN, "--connect", url), "no viewer answers", "refused")


def test_connect_to_something_that_is_not_a_viewer(cli, silent_port, monkeypatch):
    # it never answers: the probe gives up after CONNECT_TIMEOUT_S (2 s), here 0.1 s
    monkeypatch.setattr(sinks, "CONNECT_TIMEOUT_S", 0.1)
    url = f"rerun+http://127.0.0.1:{silent_port}/proxy"
    one_line_error(cli(*RUN, "--connect", url), "no viewer answers")


@pytest.mark.parametrize("flags, words", [
    (["--web-port", "99999"], ["--web-port", "99999"]),
    (["--web-port", "-1"], ["--web-port"]),
    (["--grpc-port", "0"], ["--grpc-port", "1 to 65535"]),
    (["--grpc-port", "65536"], ["--grpc-port"]),
    (["--web-port", "19999", "--grpc-port", "19999"], ["must differ"]),
    (["--bind", "localhost-ish"], ["--bind expects an IP address"]),
    (["--web-port", "http"], ["--web-port", "invalid int"]),
])
def test_serve_flags_that_cannot_work(cli, flags, words):
    one_line_error(cli(*RUN, "--serve", *flags), *words)


def test_serve_on_a_port_taken_on_loopback(cli):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        one_line_error(cli(*RUN, "--serve", "--grpc-port", str(port)), f"port {port} is not free")


@pytest.mark.parametrize("target, words", [
    ("/proc/x.rrd", ["cannot write", "/proc/x.rrd"]),
    ("/proc/newdir/x.rrd", ["cannot create", "/proc/newdir"]),
    ("/sys/x.rrd", ["cannot write", "/sys/x.rrd"]),
    (f"{LONG}.rrd", ["file name", "too long", "chars)"]),
    (f"{'b' * 250}.rrd", ["file name", "temporary name"]),  # fits, but its .partial name does not
    (f"new/{LONG}/x.rrd", ["folder name", "too long"]),
    ("afile/x.rrd", ["'afile' is not a directory"]),
    ("adir.rrd", ["'adir.rrd' is a directory"]),
    ("x.txt", ["--save expects a .rrd file name"]),
])
def test_save_where_no_file_can_be(cli, tmp_path, monkeypatch, target, words):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("a file, not a folder")
    (tmp_path / "adir.rrd").mkdir()
    before = tree(tmp_path)
    one_line_error(cli(*RUN, "--save", target), *words)
    assert tree(tmp_path) == before  # no file, no folder, no temporary file


def test_save_makes_the_folders_it_needs_and_only_keeps_them_with_the_file(cli, tmp_path):
    out = cli(*RUN, "--save", str(tmp_path / "a" / "b" / "run.rrd"))
    assert out.returncode == 0, out.stderr
    assert tree(tmp_path) == ["a", "a/b", "a/b/run.rrd"]
    assert "one step in 10 kept: log.every = 10" in out.stderr  # the recording says it decimates


def test_a_run_that_fails_midway_leaves_no_file_and_no_folder(tmp_path):
    import telerecon as tr

    # a plug-in that raises fails only its own method (tests/test_plugin_faults.py); what
    # ends a run midway is the caller's own code, here its chunk callback
    def boom(i, start, remote, local):
        if start >= 1500:
            raise RuntimeError("boom")

    sc = tr.scenario("ideal", {"sim.T": 3.0})
    with pytest.raises(RuntimeError, match="boom"):
        tr.run(sc, viewer=tr.Viewer(save=str(tmp_path / "c" / "d" / "run.rrd")), chunk=1000,
               on_chunk=boom)
    assert tree(tmp_path) == []
