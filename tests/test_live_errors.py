"""The live commands' bad input, refused before any process starts or any file is begun:
exit status 2 and one stderr line; in process (conftest's ``run_cli``).

They started ``telerecon remote|local|link|live`` processes before (tests/test_live.py);
the shell's view of a status-2 line is tests/test_cli.py's process test.
"""

from __future__ import annotations

import os
import socket
import sys

import pytest
from conftest import run_cli

from telerecon.channel import realtime as rt

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="live mode: Linux sockets")

HOST = "127.0.0.1"


def addr(port: int) -> str:
    return f"{HOST}:{port}"


@pytest.mark.parametrize("which", ["remote", "local", "link --up", "link --down"])
def test_a_busy_port_is_one_line_and_exit_2(which, tmp_path):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind((HOST, 0))
    port = busy.getsockname()[1]
    free, free2 = rt.free_udp_ports(HOST, 2)
    out = tmp_path / "out.f64"
    if which.startswith("link"):
        ports = (port, free2) if which.endswith("up") else (free2, port)
        args = ["link", "--up", f"{addr(ports[0])},{addr(free)}",
                "--down", f"{addr(ports[1])},{addr(free)}", "--packet-log", str(out)]
    else:
        args = [which, "--listen", addr(port), "--peer", addr(free),
                "--truth" if which == "remote" else "--estimates", str(out)]
    try:
        r = run_cli(*args[:1], "ideal", *args[1:], "--duration", "1", "--json")
    finally:
        busy.close()
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("telerecon: error:"), r.stderr
    flag = which.split()[-1] if which.startswith("link") else "--listen"
    assert lines[0] == f"telerecon: error: {flag} {HOST}:{port} is in use"
    assert r.stdout == ""
    assert list(tmp_path.iterdir()) == []  # no output file begun


@pytest.mark.parametrize("cmd", ["live", "link"])
@pytest.mark.parametrize("prio", ["0", "100"])
def test_an_rt_priority_out_of_range_is_one_line_and_exit_2(cmd, prio):
    a, b = rt.free_udp_ports(HOST, 2)
    extra = ["--up", f"{addr(a)},{addr(b)}", "--down", f"{addr(b)},{addr(a)}"] \
        if cmd == "link" else ["--headless"]
    r = run_cli(cmd, "ideal", *extra, "--rt-priority", prio, "--json")
    assert r.returncode == 2
    assert r.stderr.splitlines() == [f"telerecon: error: --rt-priority must be 1 to 99, "
                                     f"got {prio}"]
    assert r.stdout == ""


def test_the_keyboard_operator_without_a_terminal_is_exit_2(monkeypatch):
    """In process (``telerecon.cli.main``, stdin a pipe): the status as the shell sees it
    is tests/test_cli.py's real-process check."""
    lport, pport = rt.free_udp_ports(HOST, 2)
    r_fd, w_fd = os.pipe()
    os.close(w_fd)
    with os.fdopen(r_fd) as pipe:
        monkeypatch.setattr(sys, "stdin", pipe)
        r = run_cli("local", "ideal", "--listen", addr(lport), "--peer", addr(pport),
                    "--duration", "2", "--operator", "keyboard", "--json")
    assert r.returncode == 2
    assert r.stderr.splitlines() == [
        "telerecon: error: --operator keyboard needs a terminal; stdin is not one"], r.stderr
    assert r.stdout == ""
