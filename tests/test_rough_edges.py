"""Small promises of the command line and the build, each seen from outside (issue 27)."""

from __future__ import annotations

import json
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from telerecon.channel.realtime import free_udp_ports

REPO = Path(__file__).resolve().parents[1]


#: the links' sim.T (s)
LINK_T = 0.2


def _link(ports: list[int], *extra: str) -> tuple[subprocess.Popen, int]:
    """A ``telerecon link`` process on four of ``ports``, and the UDP port it listens on
    for states."""
    a, b, c, d = (f"127.0.0.1:{p}" for p in ports)
    return subprocess.Popen([sys.executable, "-m", "telerecon", "link", "ideal",
                             "--set", f"sim.T={LINK_T}", "--set", "channel.delay=0.1",
                             "--up", f"{a},{b}", "--down", f"{c},{d}", "--json", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), ports[2]


def _bound(port: int, proc: subprocess.Popen, timeout: float = 60) -> None:
    """Until ``proc`` has bound UDP ``port`` on 127.0.0.1 (binding it ourselves fails)."""
    deadline = time.monotonic() + timeout
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"nothing bound {port}"
        time.sleep(0.02)


def test_link_help_says_what_the_link_does_without_duration(cli):
    out = cli("link", "--help")
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    assert "--duration S run this long (s); default: until Ctrl-C (SIGINT) or SIGTERM, " \
           "or sim.T with --lockstep" in text
    # the two sides do stop after sim.T
    assert "run this long (s; default sim.T)" in " ".join(cli("remote", "--help").stdout.split())


@pytest.mark.process
def test_the_link_runs_past_sim_t_until_ctrl_c_and_for_duration_when_told():
    ports = free_udp_ports("127.0.0.1", 12)  # distinct: the three links run side by side
    timed, _ = _link(ports[4:8], "--duration", "0.3")  # started beside the other, which waits
    proc, port = _link(ports[:4])
    early, early_port = _link(ports[8:])
    try:
        # a Ctrl-C as soon as it has bound its sockets (while it loads its compiled loop)
        # ends it as cleanly as a later one: it exited 130, "interrupted", before
        _bound(early_port, early)
        early.send_signal(signal.SIGINT)
        out, err = early.communicate(timeout=30)
        assert early.returncode == 0, err
        assert json.loads(out)["up"]["forwarded"] == 0
        _bound(port, proc)  # started: it binds its sockets, then relays
        time.sleep(3 * LINK_T)  # three times sim.T past that
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        out, err = timed.communicate(timeout=60)
        assert timed.returncode == 0, err
    finally:
        for p in (proc, timed, early):
            if p.poll() is None:
                p.kill()
                p.wait()


# `run --serve` says its URL once: tests/test_serve.py's
# test_served_data_outlives_the_run_until_ctrl_c (its serving process)


# a Dask sweep leaves no scratch space behind: tests/test_sweep.py's
# test_sweep_rows_equal_single_runs[dask] (its one Dask cluster)


def _fake_report(number: float):
    """A REPRODUCTION.md from the plan's own "generated" and "made" lines, and one number."""
    from telerecon.scenarios.reproduction.plan import TEXT

    def render(date: str, secs: float) -> str:
        return "\n".join([
            "# title",
            TEXT["generated"].format(command="telerecon report", date=date, elapsed=secs,
                                     mujoco="4.0.1", numpy="2.4.6", python="3.11.7",
                                     machine="x86_64"),
            f"ISE {number:.4g}, verdict: partly",
            TEXT["made"].format(command="telerecon report", elapsed=secs)])
    return render


def test_make_report_leaves_the_report_alone_when_only_the_date_changed(tmp_path):
    from telerecon.scenarios.reproduction.report import (
        write_if_changed,
        write_unless_only_the_date_changed,
    )

    path = tmp_path / "REPRODUCTION.md"
    assert write_unless_only_the_date_changed(path, _fake_report(0.5715), "2026-12-13", 37.2)
    first = path.read_bytes()
    assert b"on 2026-12-13 in 37 s" in first
    # another day, another run time, the same numbers: the file is not touched
    mtime = path.stat().st_mtime_ns
    assert not write_unless_only_the_date_changed(path, _fake_report(0.5715), "2026-12-20",
                                                  41.9)
    assert path.read_bytes() == first and path.stat().st_mtime_ns == mtime
    # a number changed: the new text, with today's date and run time
    assert write_unless_only_the_date_changed(path, _fake_report(0.5716), "2026-12-20", 41.9)
    text = path.read_text()
    assert "on 2026-12-20 in 42 s" in text and "ISE 0.5716" in text
    # reproduction.json (no date in it) is written only when it differs
    js = tmp_path / "reproduction.json"
    assert write_if_changed(js, "{}") and not write_if_changed(js, "{}")
    assert write_if_changed(js, '{"a": 1}') and js.read_text() == '{"a": 1}'


def _make_n(target: str, venv) -> list[str]:
    make = shutil.which("make")
    if make is None:
        pytest.skip("no make here")
    p = subprocess.run([make, "-n", target, f"VENV={venv}"], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return p.stdout.splitlines()


@pytest.mark.process
def test_make_demo_installs_the_package_without_the_test_extra(tmp_path):
    """From a bare machine: demo installs only the package's dependencies, test all."""
    venv = tmp_path / "venv"  # not there: make plans every step
    demo = [line for line in _make_n("demo", venv) if "pip install" in line]
    assert demo and all("[" not in line for line in demo), demo
    assert any(line.endswith("pip install --quiet -e .") for line in demo), demo
    assert any("telerecon run ideal" in line for line in _make_n("demo", venv))
    test = [line for line in _make_n("test", venv) if "pip install" in line]
    assert any("-e '.[test]'" in line for line in test), test
