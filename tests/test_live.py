"""The live mode for real: three processes, real loopback sockets, real signals, a real pty.

Every test starts ``telerecon`` processes (``python -m telerecon``), talks to
them over UDP on 127.0.0.1 and reads what they print and write.  Runs are a
few seconds of wall-clock time each; every process is killed in ``finally``
so a failing test leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import resource
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest
from conftest import run_cli

from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.local.node import estimate_width

pytestmark = [pytest.mark.skipif(not sys.platform.startswith("linux"),
                                 reason="live mode: Linux sockets, signals and ptys"),
              pytest.mark.process]

HOST = "127.0.0.1"
G0 = ["--set", "sim.gravity=0"]


def tl(*args: str) -> list[str]:
    return [sys.executable, "-m", "telerecon", *args]


def addr(port: int) -> str:
    return f"{HOST}:{port}"


def start(argv: list[str], **kw) -> subprocess.Popen:
    kw.setdefault("stdout", subprocess.PIPE)
    kw.setdefault("stderr", subprocess.PIPE)
    return subprocess.Popen(argv, start_new_session=True, **kw)


def kill(*procs: subprocess.Popen | None) -> None:
    """SIGKILL each process group still there, and reap it."""
    for p in procs:
        if p is not None and p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def finish(p: subprocess.Popen, timeout: float = 60) -> tuple[int, str, str]:
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out.decode() if isinstance(out, bytes) else out, \
        err.decode() if isinstance(err, bytes) else err


def last_json(text: str) -> dict:
    lines = [x for x in text.splitlines() if x.startswith("{")]
    assert lines, f"no JSON line in {text!r}"
    return json.loads(lines[-1])


def wait_rows(path, width: int, rows: int, timeout: float = 60) -> None:
    """Until the RowFile at ``path`` holds ``rows`` rows (it writes 1024 at a time)."""
    deadline = time.monotonic() + timeout
    while not (os.path.exists(path) and os.path.getsize(path) >= rows * width * 8):
        assert time.monotonic() < deadline, f"{path} never reached {rows} rows"
        time.sleep(0.02)


def _read_stderr_until(p: subprocess.Popen, needle: bytes, timeout: float = 120) -> bytes:
    """What ``p`` wrote on stderr until ``needle`` came (read off its pipe, so that the
    rest is still there for :func:`finish`)."""
    fd, buf = p.stderr.fileno(), b""
    deadline = time.monotonic() + timeout
    while needle not in buf:
        left = deadline - time.monotonic()
        assert left > 0 and p.poll() is None, (p.poll(), buf)
        r, _, _ = select.select([fd], [], [], left)
        if r:
            chunk = os.read(fd, 4096)
            assert chunk, buf
            buf += chunk
    return buf


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


# ---------------------------------------------------------------------- 1. a 10 s live run


def _fifo_permitted() -> bool:
    r = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                        "os.SCHED_FIFO, os.sched_param(10))"], capture_output=True)
    return r.returncode == 0


def _no_display() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


METHODS6 = ["proposed", "twin", "hold", "extrapolate", "no_torque", "hgp"]
#: the forward link as long as the state link: the clock exchange assumes a symmetric
#: round trip (an asymmetry of a would bias the offset by a / 2)
SCEN10 = ["--set", "sim.T=10", "--set", "channel.delay=1", "--set",
          "channel.forward.delay=1", *G0, "--set", f"local.methods={json.dumps(METHODS6)}"]
#: live against run, relative ISE difference, T = 10 s.  Measured 0.1-0.5 % for proposed,
#: hold and extrapolate; the twin (ISE 7e-5 rad^2 s, 500 times below hold's) 1.3-1.5 % on a
#: quiet machine and 9.9 % on a loaded one (1,200 deadline misses: a late tick is caught
#: up in one chunk under one command, which only the twin, modelling the commands, sees).
#: This run (--clock sync, forward delay 1 s), six times at load 1.5-6 with 13-20 %
#: deadline misses (five of them with the link under SCHED_FIFO, which costs the nodes
#: deadlines): 0.06-0.9 % for proposed, hold and extrapolate, up to 0.8 % for no_torque
#: and 1.1 % for hgp, 0.9-10 % for the twin
ISE_REL_TOL = {"proposed": 0.02, "hold": 0.02, "extrapolate": 0.02, "twin": 0.2,
               "no_torque": 0.02, "hgp": 0.02}
#: the remote's clock 5 s ahead of the local side's (as on a second host), found by the
#: clock exchange
LIVE10 = ["live", "ideal", *SCEN10, "--clock", "sync", "--clock-offset", "5.0", "--json"]
#: whether this machine lets a process take SCHED_FIFO (the keyboard run's link asks)
FIFO = _fifo_permitted()


@pytest.fixture(scope="module")
def live10(tmp_path_factory):
    """One 10 s ``live`` run that shows three things at once (three tests below read it):
    it matches ``run``; ``--clock sync`` finds the remote's clock 5 s ahead; and with no
    viewer flag where there is no display it records nothing and says so (it runs in a
    folder of its own), its link at no real-time priority, not asked for one.  The batch
    ``run`` of the same scenario, in process, is its reference."""
    cwd = tmp_path_factory.mktemp("live10")
    live = subprocess.run(tl(*LIVE10), capture_output=True, text=True, timeout=120, cwd=cwd,
                          env=_no_display())
    assert live.returncode == 0, live.stderr
    sim = run_cli("run", "ideal", *SCEN10, "--headless", "--json")  # the batch: in process
    assert sim.returncode == 0, sim.stderr
    return live, json.loads(live.stdout)["metrics"], json.loads(sim.stdout)["metrics"], cwd


@pytest.mark.realtime
def test_a_10_s_live_run_over_loopback_matches_run(live10):
    _, lm, sm, _ = live10
    rtm = lm["realtime"]
    assert rtm["mode"] == "realtime"
    assert rtm["remote"]["ticks"] == 10_000 and rtm["local"]["ticks"] == 10_000
    assert 9_990 <= rtm["aligned_ticks"] <= 10_000
    for side in ("remote", "local"):
        assert rtm[side]["malformed_dropped"] == 0
    diffs = {}
    for m in METHODS6:
        a, b = lm[m]["ise_q"], sm[m]["ise_q"]
        assert math.isfinite(a) and not lm[m]["diverged"], m
        diffs[m] = rel(a, b)
    print("live vs run, relative ISE difference:", diffs)
    assert all(diffs[m] < ISE_REL_TOL[m] for m in diffs), diffs
    # the link: every sample sent is delivered, lost or still in flight at the end, and
    # the split is the simulated channel's (d = 1 s: the last second is in flight).  The
    # remote also answered the clock probes before tick 0 (one state packet each, at
    # rest): the local side got every one (no loss), and counted them apart
    link, slink = lm["link"], sm["link"]
    probes = rtm["local"]["clock"]["probe_replies"]
    assert probes > 0
    assert slink["sent"] == 10_000 and link["sent"] == 10_000 + probes
    assert link["sent"] == link["delivered"] + link["lost"] + link["in_flight"]
    assert link["lost"] == 0 and link["duplicated"] == 0
    assert abs(link["delivered"] - slink["delivered"]) <= 10, (link, slink)
    assert 1.0 <= link["max_age_s"] < 1.5  # never younger than d; a stall adds (80 ms seen)
    # the transport the sockets and the relay add is measured, packet by packet (the
    # probe replies too)
    assert rtm["transport_added_down"]["packets"] == link["delivered"] + probes
    # ... net of the remote's 5 s clock offset, which the scoring knows (the emulated
    # host's): what loopback adds is well under a tick, never negative beyond noise
    for way in ("down", "up"):
        added = rtm[f"transport_added_{way}"]
        assert -1.0 < added["p50_ms"] <= added["p99_ms"] < 50.0, (way, added)


# ---------------------------------------------------------------------- 3. bad datagrams
# in process: tests/test_datagrams.py (the nodes' own receive code, on real sockets)


def _bound(port: int, timeout: float = 60) -> None:
    """Until a process has bound UDP ``port`` on HOST (binding it ourselves fails)."""
    deadline = time.monotonic() + timeout
    while True:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((HOST, port))
        except OSError:
            return
        finally:
            s.close()
        assert time.monotonic() < deadline, f"nothing bound {port}"
        time.sleep(0.02)


# ---------------------------------------------------------------------- 4. remote killed


@pytest.mark.realtime
def test_the_remote_killed_and_restarted_mid_run(tmp_path):
    up, down, rport, lport = rt.free_udp_ports(HOST, 4)
    scen = ["ideal", "--set", "channel.delay=0.1", *G0,
            "--set", 'local.methods=["proposed","twin"]']
    remote_argv = [*scen, "--listen", addr(rport), "--peer", addr(down), "--duration", "15",
                   "--json"]
    est = tmp_path / "est.f64"
    width = estimate_width(2, ["proposed", "twin"])
    link = remote = remote2 = local = None
    try:
        link = start(tl("link", *scen, "--up", f"{addr(up)},{addr(rport)}",
                        "--down", f"{addr(down)},{addr(lport)}", "--json"))
        remote = start(tl("remote", *remote_argv, "--truth", str(tmp_path / "t1.f64")))
        local = start(tl("local", *scen, "--listen", addr(lport), "--peer", addr(up),
                         "--duration", "60", "--json", "--estimates", str(est),
                         "--set", "local.max_age=0.3", "--save", str(tmp_path / "local.rrd")))
        # the local side's console (its stderr) says when the samples come
        _read_stderr_until(local, b"first sample received")
        assert remote.poll() is None
        os.kill(remote.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        remote.wait()
        time.sleep(0.3)  # the outage: this, the new remote's start and its first sample's trip
        remote2 = start(tl("remote", *remote_argv, "--truth", str(tmp_path / "t2.f64")))
        _read_stderr_until(local, b"remote restarted")  # its first sample came
        time.sleep(0.6)  # and more: the local side uses them (the last 500 ticks, below)
        assert local.poll() is None  # the local side kept running all along
        local.send_signal(signal.SIGTERM)  # ends it cleanly, statistics printed
        code, out, err = finish(local)
        assert code == 0, err
        assert remote2.poll() is None
        remote2.send_signal(signal.SIGTERM)
        code2, out2, err2 = finish(remote2)
        assert code2 == 0, err2
        link.send_signal(signal.SIGTERM)
        code3, out3, err3 = finish(link)
        assert code3 == 0, err3
    finally:
        kill(link, remote, remote2, local)
    stats = last_json(out)
    rx = stats["receive"]
    assert rx["link_downs"] == 1
    rows = rt.read_rows(str(est), width)
    # every tick written, and it ran through it all: the outage (more than 0.5 s, below)
    # and the new remote's samples (0.6 s)
    assert len(rows) == stats["ticks"] > 500 + 600
    valid = rows[:, 2] > 0
    first = int(np.argmax(valid))
    assert valid[first]
    assert rx["down_ticks"] == int((~valid[first:]).sum())
    # the outage: from the killed remote's last sample aged past max_age, to the
    # restarted remote's first sample arriving (its tick 0 stamp plus the link's 0.1 s)
    t2 = rt.read_rows(str(tmp_path / "t2.f64"), 2 + 6 * 2)
    expected = (t2[0, 1] + 0.1) - (t_kill + 0.3)
    print("down ticks", rx["down_ticks"], "expected from the kill and the restart (s)", expected)
    assert expected > 0.5
    assert abs(rx["down_ticks"] * 1e-3 - expected) < 0.03, (rx["down_ticks"], expected)
    # the restarted remote (sequence from 0, a new session) is used: valid again at the end
    assert valid[-500:].all()
    remote2_stats = last_json(out2)
    assert remote2_stats["commands_received"] > 0  # the local side went on commanding
    # a fresh sample nearly every valid tick, but those on which the killed remote's last
    # sample aged until it was dropped (under max_age: 300 ticks)
    assert rx["delivered"] >= 0.9 * (valid.sum() - 300)
    assert last_json(out3)["down"]["forwarded"] >= rx["delivered"]
    # and the recording marks it: link_up 0 when it went down, 1 when it came back
    from telerecon import rrread

    ups = {e: v for e, v in rrread.read_all_scalars(tmp_path / "local.rrd").items()
           if e.endswith("channel/link_up")}
    assert len(ups) == 1, list(rrread.read_all_scalars(tmp_path / "local.rrd"))
    t_up, v_up = next(iter(ups.values()))
    assert v_up.ravel().tolist() == [0.0, 1.0]
    went_down = first + int(np.argmax(~valid[first:]))
    came_back = went_down + int(np.argmax(valid[went_down:]))
    np.testing.assert_allclose(t_up, [went_down * 1e-3, came_back * 1e-3], atol=0.06)


# ---------------------------------------------------------------------- 5. local killed


@pytest.mark.realtime
def test_the_local_killed_the_remote_holds_its_last_reference_and_goes_on(tmp_path):
    rport, lport = rt.free_udp_ports(HOST, 2)
    scen = ["ideal", "--set", "channel.delay=0.1", *G0, "--set", 'local.methods=["hold"]']
    truth = tmp_path / "truth.f64"
    width = 2 + 6 * 2
    remote = local = None
    try:
        remote = start(tl("remote", *scen, "--listen", addr(rport), "--peer", addr(lport),
                          "--duration", "60", "--json", "--truth", str(truth)))
        local = start(tl("local", *scen, "--listen", addr(lport), "--peer", addr(rport),
                         "--duration", "30"))
        # the local side's console: it ticks, so it commands (every tick, from its tick 0)
        _read_stderr_until(local, b"first sample received")
        time.sleep(0.3)  # the commands move the remote's reference (0.5 sin(0.2 t))
        assert local.poll() is None
        os.kill(local.pid, signal.SIGKILL)
        local.wait()
        time.sleep(1.7)  # the remote alone
        assert remote.poll() is None  # it went on
        remote.send_signal(signal.SIGTERM)  # ends it cleanly, statistics printed
        code, out, err = finish(remote)
    finally:
        kill(remote, local)
    assert code == 0, err
    stats = last_json(out)
    tr = rt.read_rows(str(truth), width)
    # every tick ran, sent and was written, 1.7 s of them after the kill
    assert stats["ticks"] == stats["state_packets_sent"] == len(tr) > 1700
    assert stats["commands_received"] > 0
    q_ref = tr[:, 2 + 4 * 2: 2 + 5 * 2]
    # the reference moved while commands came (from the one it holds before any), and
    # the last one is held after the kill
    assert not np.array_equal(q_ref[0], q_ref[-1])
    assert (q_ref[-1500:] == q_ref[-1]).all()


# ---------------------------------------------------------------------- 6. busy port


# in process: tests/test_live_errors.py


# ---------------------------------------------------------------------- 7. Ctrl-C of live


def _children(pid: int, want: int, timeout: float = 60) -> list[psutil.Process]:
    """At least ``want`` children of ``pid``, each past its exec: between fork and exec a
    child still shows its parent's command line (a fresh clone's run once caught one)."""
    deadline = time.monotonic() + timeout
    parent = psutil.Process(pid)
    argv = parent.cmdline()
    while True:
        kids = parent.children(recursive=True)
        if len(kids) >= want and all(k.cmdline() != argv for k in kids):
            return kids
        assert time.monotonic() < deadline, f"only {len(kids)} children"
        time.sleep(0.05)


def _run_dir(kids: list[psutil.Process]) -> str:
    """The temporary folder ``live`` gave its children (the remote's ``--truth FILE``)."""
    for k in kids:
        argv = k.cmdline()
        if "--truth" in argv:
            return os.path.dirname(argv[argv.index("--truth") + 1])
    raise AssertionError("no child with --truth")


def _gone(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    deadline = time.monotonic() + timeout
    while True:
        alive = []
        for p in procs:
            with contextlib.suppress(psutil.NoSuchProcess):
                if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                    alive.append(p)
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


LIVE30 = ["live", "ideal", "--set", "sim.T=30", "--set", "channel.delay=0.5", *G0,
          "--set", 'local.methods=["hold"]', "--headless", "--json"]

# The two tests below are about processes and signals, not time: they wait for what the
# live run prints (its first status line), assert nothing about its ticks, and bound only
# its end (Ctrl-C to exit: 0.5-0.7 s measured at load 3-5, against 8 s).  So they share
# the machine with the other process tests (not realtime).


@pytest.fixture(scope="module")
def two_lives():
    """Two ``live`` runs started at once and running (built, bound, past GO: the local
    process's console has printed its status line of tick 0), one for Ctrl-C and one for
    SIGKILL: the two tests below share the wait.  Each with what it wrote on stderr."""
    procs = {}
    try:
        for name in ("ctrl_c", "sigkill"):
            procs[name] = start(tl(*LIVE30))
        yield {name: (p, _read_stderr_until(p, b"local t=")) for name, p in procs.items()}
    finally:
        kill(*procs.values())


def test_ctrl_c_of_live_leaves_no_process(two_lives):
    p, err0 = two_lives["ctrl_c"]
    kids = []
    try:
        kids = _children(p.pid, 3)
        names = sorted(next(a for a in k.cmdline() if a in ("remote", "local", "link"))
                       for k in kids)
        assert names == ["link", "local", "remote"]
        assert p.poll() is None
        kids = psutil.Process(p.pid).children(recursive=True)  # any grandchild too
        tmp = _run_dir(kids)
        assert os.path.isdir(tmp)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        code, out, err = finish(p, timeout=20)
        took = time.monotonic() - t0
        err = err0.decode() + err
    finally:
        kill(p)
        for k in _gone(kids, 0):
            k.kill()
    assert code == 130, err
    assert took < 8
    # the local process's console (its status lines, "local t=...") and then the one line
    assert [x for x in err.splitlines() if not x.startswith("local t=")] == [
        "telerecon: interrupted"], err
    assert out == ""
    assert _gone(kids, 5) == []
    assert not os.path.exists(tmp)  # nor its trajectories


def test_sigkill_of_live_takes_its_children_down(two_lives):
    p, _ = two_lives["sigkill"]
    kids, tmp = [], None
    try:
        kids = _children(p.pid, 3)
        assert p.poll() is None
        kids = psutil.Process(p.pid).children(recursive=True)
        tmp = _run_dir(kids)
        p.kill()
        p.wait()
        alive = _gone(kids, 8)
    finally:
        kill(p)
        for k in _gone(kids, 0):
            k.kill()
        if tmp:  # a killed live cannot remove its folder: the test does
            shutil.rmtree(tmp, ignore_errors=True)
    assert alive == [], alive


# ---------------------------------------------------------------------- 8. the keyboard


UP = b"\x1b[A"


@contextlib.contextmanager
def on_a_pty(argv: list[str], **kw):
    """Run ``argv`` on a pseudo-terminal (its stdin, stdout and stderr; ``kw`` to Popen):
    yields the process, the terminal's master side and a buffer for what it printed;
    kills the process and closes the terminal on the way out."""
    master, slave = os.openpty()
    p = None
    try:
        p = start(argv, stdin=slave, stdout=slave, stderr=slave, **kw)
        os.close(slave)
        slave = None
        yield p, master, bytearray()
    finally:
        kill(p)
        os.close(master)
        if slave is not None:
            os.close(slave)


def _read_until(master: int, buf: bytearray, needle: bytes, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while needle not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        r, _, _ = select.select([master], [], [], left)
        if r:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # EIO: the other side closed
                return needle in buf
            if not chunk:
                return needle in buf
            buf += chunk
    return True


@pytest.mark.realtime
def test_the_keyboard_operator_through_a_pty():
    lport, pport = rt.free_udp_ports(HOST, 2)
    with on_a_pty(tl("local", "ideal", "--listen", addr(lport), "--peer", addr(pport),
                     "--duration", "5", "--operator", "keyboard", "--json",
                     "--set", 'local.methods=["hold"]')) as (p, master, buf):
        # the terminal is in cbreak mode before the keys' help is printed: keys typed from
        # now on wait for the first read
        assert _read_until(master, buf, b"operator keys", 60), bytes(buf)
        for k in (b"2", UP, UP, UP):
            os.write(master, k)
            time.sleep(0.05)
        os.write(master, b"q")
        t_q = time.monotonic()
        assert _read_until(master, buf, b"}", 30), bytes(buf)
        code = p.wait(30)
        took = time.monotonic() - t_q
    assert code == 0, bytes(buf)
    text = bytes(buf).decode().replace("\r\n", "\n")
    stats = last_json(text)
    op = stats["operator"]
    assert op["offsets"] == [0.0, 3 * 0.05]
    assert op["selected"] == 1 and op["keys"] == 5 and op["quit"] is True
    assert stats["ticks"] < 5000 and took < 3  # q ended it early
    assert "Traceback" not in text


# the keyboard operator without a terminal: in process, tests/test_live_errors.py


# ---------------------------------------------------------------------- 9. clock offset


#: the clock test's methods (sync against the batch, which has no clock to find): measured
#: at most 0.12 % against a shared-clock live run (T = 6 s)
CLOCK_METHODS = ("proposed", "no_torque", "hgp", "hold", "extrapolate")
CLOCK_REL_TOL = 0.02


@pytest.mark.realtime
def test_clock_sync_finds_a_5_s_offset_within_1_ms_and_the_ise_is_unchanged(live10):
    """The 10 s run's local side on ``--clock sync``, the remote's clock 5 s ahead; the
    shared clock's half (no clock estimated) is the keyboard run's below."""
    _, a, b, _ = live10
    clock = a["realtime"]["local"]["clock"]
    assert abs(clock["offset_s"] - 5.0) < 1e-3, clock
    assert abs(clock["delay_s"] - 2.0) < 0.01  # the round trip: 1 s each way
    assert a["link"]["max_age_s"] >= 1.0 and a["link"]["reordered"] == 0
    diffs = {m: rel(a[m]["ise_q"], b[m]["ise_q"]) for m in CLOCK_METHODS}
    print("sync vs run, relative ISE difference:", diffs)
    assert max(diffs.values()) < CLOCK_REL_TOL, diffs


# the unit under the clock test (OnlineLocal ages with the tick's offset): in process,
# tests/test_clocksync.py


#: the keyboard run's horizon (s): the keys go in as it starts, the nudged target reaches
#: the remote at once (no forward delay) and its samples the local side 0.5 s later; the
#: twin's ISE stays ~400 times below hold's (as at 4 s)
PTY_T = 1.5


@pytest.fixture(scope="module")
def keyboard_live(tmp_path_factory):
    """``live --operator keyboard --spawn`` on a pty, with no display, in a folder of its
    own, the link under SCHED_FIFO where the kernel permits it: its terminal's text, its
    metrics and the folder (two tests below read it)."""
    tmp = tmp_path_factory.mktemp("keyboard")
    with on_a_pty(tl("live", "ideal", "--set", f"sim.T={PTY_T}", "--set", "channel.delay=0.5",
                     *G0, "--set", 'local.methods=["twin","hold"]', "--operator", "keyboard",
                     "--json", "--spawn", *(["--rt-priority", "10"] if FIFO else [])),
                  cwd=tmp, env=_no_display()) as (p, master, buf):
        assert _read_until(master, buf, b"operator keys", 120), bytes(buf)
        for k in (b"2", UP, UP, UP):
            os.write(master, k)
            time.sleep(0.05)
        assert _read_until(master, buf, b"recording saved", 90), bytes(buf)
        code = p.wait(60)
    assert code == 0, bytes(buf)
    text = bytes(buf).decode().replace("\r\n", "\n")
    return text, last_json(text)["metrics"], tmp


@pytest.mark.realtime
def test_the_keyboard_operator_steers_a_whole_live_run_through_a_pty(keyboard_live):
    """``live --operator keyboard``: the local child keeps the terminal, GO comes on a pipe;
    the remote really follows the nudged target, and the twin, told what was sent, tracks.

    The run asks for a viewer (``--spawn``) where no display exists, so it also shows
    the other half of :func:`test_live_with_no_viewer_and_no_display_records_nothing_and_says_so`:
    it saves into a new ``recordings/`` file and says so.  And, not asked for it, it runs
    on the shared clock (no offset estimated: the 10 s run's ``--clock sync`` is the other
    half)."""
    text, m, tmp = keyboard_live
    assert "Traceback" not in text
    files = list((tmp / "recordings").iterdir())
    assert len(files) == 1 and files[0].suffix == ".rrd" and files[0].stat().st_size > 10_000
    assert f"recording saved to recordings/{files[0].name}" in text
    out = files[0]
    assert m["realtime"]["local"]["operator"]["offsets"] == [0.0, 3 * 0.05]
    assert "clock" not in m["realtime"]["local"]
    # the remote followed the nudged target: its applied reference, in the recording,
    # ends 0.15 rad above the scenario's (joint b: 0.5 sin(0.2 t))
    from telerecon import rrread

    t, q_ref = rrread.read_scalars(out, "remote/q_ref/b")
    assert abs(q_ref[-1, 0] - (0.5 * np.sin(0.2 * t[-1]) + 0.15)) < 2e-3
    # the twin models what was sent (the record), so it still tracks the nudged arm
    assert m["twin"]["ise_q"] is not None and m["twin"]["ise_q"] < m["hold"]["ise_q"]


# ---------------------------------------------------------------------- the link under SCHED_FIFO


@pytest.mark.realtime
@pytest.mark.skipif(not FIFO, reason="SCHED_FIFO is not permitted here")
def test_the_link_relays_under_sched_fifo_when_asked(keyboard_live):
    """The keyboard run asks for it (its checks do not hang on the nodes' deadlines, which
    a SCHED_FIFO link costs); not asked, no priority: the 10 s run's, in
    :func:`test_live_with_no_viewer_and_no_display_records_nothing_and_says_so`."""
    link = keyboard_live[1]["realtime"]["link"]
    assert link["rt_priority"] == 10  # read back from the kernel by the link process
    assert link["release_late_p99_ms"] is not None


@pytest.mark.skipif(shutil.which("setpriv") is None or os.geteuid() != 0
                    or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] != 0,
                    reason="needs root, setpriv and no rtprio limit, to take CAP_SYS_NICE away")
def test_sched_fifo_refused_is_one_line_and_exit_2_with_no_process_left():
    # without CAP_SYS_NICE (and with no rtprio limit) the kernel refuses SCHED_FIFO
    r = subprocess.run(["setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice",
                        *tl("live", "ideal", "--set", "sim.T=3", "--rt-priority", "10",
                            "--headless", "--json")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "SCHED_FIFO is not permitted" in lines[0], r.stderr
    assert r.stdout == ""
    assert not [p for p in psutil.process_iter(["cmdline"])
                if "--rt-priority" in (p.info["cmdline"] or []) and p.pid != os.getpid()]


# an --rt-priority out of range: in process, tests/test_live_errors.py


@pytest.mark.realtime
def test_live_with_no_viewer_and_no_display_records_nothing_and_says_so(live10):
    """As a run: a live run leaves a recording only when asked (--save, or --spawn
    without a display, which saves into a new recordings/ file: that half in
    :func:`test_the_keyboard_operator_steers_a_whole_live_run_through_a_pty`).

    The run is the 10 s one (no viewer flag, no display, a folder of its own), and it
    also shows that the link runs at no real-time priority unless asked
    (:func:`test_the_link_relays_under_sched_fifo_when_asked` asks), and each process's
    tick thread on the short scheduler slice (tests/test_slice.py)."""
    r, lm, _, cwd = live10
    assert "nothing recorded" in r.stderr and list(cwd.iterdir()) == []
    assert lm["realtime"]["link"]["rt_priority"] is None
    # each process's tick thread runs on the short slice, as this kernel gives one
    slice_here = []
    t = threading.Thread(target=lambda: slice_here.append(rt.short_slice()))
    t.start()
    t.join(10)
    for side in ("remote", "local", "link"):
        assert lm["realtime"][side]["slice_us"] == slice_here[0], side


#: datagrams sent to each link by the relay test
RELAY_N = 1500


@pytest.fixture(scope="module")
def relay_links(tmp_path_factory):
    """A link process for each delay of the test below, started at once and fed at once
    (its two cases share the wait for the start and the traffic's 0.75 s): delay ->
    (exit code, stdout, stderr, seq -> time sent, seq -> time received, packet log)."""
    links, rxs = {}, {}
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    z = np.zeros(2)
    out = {}
    try:
        for delay in (0.005, 0.001):
            up, down, target = rt.free_udp_ports(HOST, 3)
            log = tmp_path_factory.mktemp("relay") / "relay"
            links[delay] = (start(tl("link", "ideal", "--up", f"{addr(up)},{addr(target)}",
                                     "--down", f"{addr(down)},{addr(target)}", "--set",
                                     f"channel.delay={delay}", "--set", "channel.jitter=0.002",
                                     "--packet-log", str(log), "--json")), down, target, log)
            rxs[delay] = rt.udp_socket(HOST, target, "test")
        for _, down, _, _ in links.values():
            _bound(down)
        sent = {delay: {} for delay in links}
        got = {delay: {} for delay in links}

        def drain() -> None:
            for delay, rx in rxs.items():
                for data, t_rx in rt.drain(rx):
                    got[delay][wire.decode(data, 2, (wire.STATE,)).seq] = t_rx

        for k in range(RELAY_N):
            for delay, (_, down, _, _) in links.items():
                t = rt.clock()
                tx.sendto(wire.state(7, k, t, t, 0.0, 0.0, -1, z, z, z, z), (HOST, down))
                sent[delay][k] = t
            if k % 4 == 3:
                time.sleep(0.002)  # ~2 kHz on average, bursts of four
            drain()
        t_end = time.monotonic() + 5
        while any(len(g) < RELAY_N for g in got.values()) and time.monotonic() < t_end:
            select.select(list(rxs.values()), [], [], 0.1)
            drain()
        for delay, (link, _, _, log) in links.items():
            link.send_signal(signal.SIGTERM)
            out[delay] = (*finish(link), sent[delay], got[delay], log)
    finally:
        kill(*(v[0] for v in links.values()))
        for rx in rxs.values():
            rx.close()
        tx.close()
    return out


@pytest.mark.realtime
@pytest.mark.parametrize(("delay", "waits_on"), [(0.005, ["up"]), (0.001, ["up", "down"])])
def test_the_relay_never_releases_early_whether_it_waits_on_a_socket_or_not(delay, waits_on,
                                                                          relay_links):
    """With every delay >= 2 ms the relay does not wait on the state socket (a send
    wakes nobody) and reads it when it wakes: still no packet leaves before its delay
    has passed since it came in, and none is lost."""
    code, out, err, sent, got, log_path = relay_links[delay]
    N = RELAY_N
    assert code == 0, err
    stats = last_json(out)
    assert stats["waits_on"] == waits_on
    assert stats["down"]["lost"] == 0
    missing = sorted(set(range(N)) - set(got))
    assert missing == [], f"{len(missing)} never came: {stats['down']}"
    log = rt.read_rows(f"{log_path}.down", 4)  # seq, t_send, delay, t_out
    assert len(log) == N
    delay_of = dict(zip(log[:, 0].astype(int).tolist(), log[:, 2].tolist(), strict=True))
    assert min(delay_of.values()) >= delay  # the emulated delay: d0 plus jitter
    early = [(k, got[k] - sent[k] - delay_of[k]) for k in range(N)
             if got[k] - sent[k] < delay_of[k]]
    assert early == [], f"{len(early)} early, the first by {early[0][1] * 1e6:.1f} µs"
