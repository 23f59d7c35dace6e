"""``run --serve`` and ``run --connect`` with real processes, real sockets and a real Rerun client.

The served data must outlive the run until Ctrl-C, on 127.0.0.1 only; the
server must go away with telerecon (Ctrl-C, SIGTERM, even SIGKILL); a client
that connects late must get every sample a ``--save`` of the same run holds.
"""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from telerecon import rrread
from telerecon.config import load_scenario
from telerecon.sinks import rerun_binary

pytestmark = [
    pytest.mark.process,
    pytest.mark.skipif(not sys.platform.startswith("linux"),
                       reason="reads /proc for listening sockets and children"),
    # what a client saves from a stream has no footer; read_all_scalars streams it
    pytest.mark.filterwarnings("ignore:RRD file has no footer"),
]

RUN = ("run", "ideal", "--set", "sim.T=3")  # ideal has d = 2 s
#: a serving process that is only signalled: its run's length shows nothing
SHORT = ("run", "ideal", "--set", "sim.T=0.5", "--set", "channel.delay=0.1")
#: a paced run (--realtime) long enough to kill its viewer in the middle: 2 s of wall time
PACED = ("run", "ideal", "--set", "sim.T=2", "--set", "channel.delay=1", "--realtime")
#: how long after its run the served data must still be there: the SDK's in-process
#: server, which telerecon used before, closed about 4 s after the run
OUTLIVES_S = 6.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> set[str]:
    """Addresses that listen on TCP ``port`` on this machine, from /proc/net/tcp{,6}."""
    out = set()
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state != "0A" or int(p, 16) != port:  # 0A: LISTEN
                continue
            if v6:
                out.add("::" if int(addr, 16) == 0 else addr)
            else:
                out.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


def connected_to(port: int) -> bool:
    """Whether some socket on this machine has an established connection to ``port``."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if os.path.exists(table):
            for line in Path(table).read_text().splitlines()[1:]:
                f = line.split()
                if f[3] == "01" and int(f[2].split(":")[1], 16) == port:  # 01: ESTABLISHED
                    return True
    return False


def children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_until(cond, timeout: float, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


def _spawn_serving(tmp_path, run, *extra):
    """``telerecon RUN... --serve`` as a real process, just started."""
    web, grpc = free_port(), free_port()
    err = tmp_path / "stderr.txt"
    proc = subprocess.Popen([sys.executable, "-m", "telerecon", *run, "--serve", "--web-port",
                             str(web), "--grpc-port", str(grpc), *extra],
                            stdout=subprocess.DEVNULL, stderr=err.open("w"))
    return proc, web, grpc, err


def _serving(started):
    """``started`` once it says it is serving."""
    proc, _, _, err = started
    ok = wait_until(lambda: "serving the web viewer" in err.read_text() or proc.poll() is not None,
                    120)
    assert ok and proc.poll() is None, err.read_text()
    return started


#: the serving processes the tests below signal, one each (what they run, extra arguments)
SERVERS = {"ctrl_c": (RUN, ()), "sigterm_bind": (SHORT, ("--bind", "0.0.0.0")),
           "sigkill": (SHORT, ())}


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    """Every process of SERVERS, started at once by the module's first test (their start-ups
    overlap); each test takes its own once it serves.  The Ctrl-C test, which must find the
    data still served OUTLIVES_S after its run, is the module's last: its wait has passed by
    then, while the other tests ran."""
    started = {name: _spawn_serving(tmp_path_factory.mktemp(name), run, *extra)
               for name, (run, extra) in SERVERS.items()}
    try:
        yield lambda name: _serving(started[name])
    finally:
        for proc, *_ in started.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)


def download(grpc: int, out: Path, want: dict) -> None:
    """What the server holds, saved by the real Rerun client (``rerun URL --save``).

    The client saves for as long as it runs: it is stopped once the file holds every
    series of ``want`` (a ``--save`` of the same run) with as many samples, and has not
    grown for 0.3 s (the server sent its whole buffer), or after 60 s.  The caller then
    compares the file with ``want`` value by value."""
    client = subprocess.Popen([rerun_binary(), f"rerun+http://127.0.0.1:{grpc}/proxy", "--save",
                               str(out), "--port", "0", "--bind", "127.0.0.1"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sizes = []

    def complete() -> bool:
        sizes.append(out.stat().st_size if out.exists() else 0)
        if len(sizes) < 4 or sizes[-1] == 0 or len(set(sizes[-4:])) != 1:
            return False
        try:
            got = rrread.read_all_scalars(out)
        except Exception:  # noqa: BLE001 - a message the client is still writing
            return False
        return got.keys() == want.keys() and all(len(got[e][0]) == len(t)
                                                 for e, (t, _) in want.items())

    try:
        wait_until(complete, 60, step=0.1)  # 4 equal sizes in a row: 0.3 s without growth
    finally:
        client.send_signal(signal.SIGINT)
        client.wait(10)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("saved") / "ideal.rrd"
    out = run_cli(*RUN, "--save", str(path))
    assert out.returncode == 0, out.stderr
    return path


def test_bound_to_every_interface_on_request_and_stopped_cleanly_by_sigterm(servers):
    proc, web, grpc, err = servers("sigterm_bind")
    (server,) = children(proc.pid)
    assert listening(grpc) == {"0.0.0.0"} and listening(web) == {"0.0.0.0"}  # --bind 0.0.0.0
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(15) == 0, err.read_text()
    assert "Traceback" not in err.read_text()
    assert wait_until(lambda: not alive(server), 5)
    assert not listening(grpc) and not listening(web)


def test_the_server_dies_with_a_sigkilled_telerecon(servers):
    proc, web, grpc, _ = servers("sigkill")
    (server,) = children(proc.pid)
    proc.kill()
    proc.wait(10)
    assert wait_until(lambda: not alive(server), 5)  # PR_SET_PDEATHSIG
    assert wait_until(lambda: not listening(grpc) and not listening(web), 5)


def test_connect_streams_to_a_running_viewer(tmp_path, saved, cli):
    port = free_port()
    server = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port",
                               str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: "127.0.0.1" in listening(port), 15)
        out = cli(*RUN, "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
        assert out.returncode == 0, out.stderr
        assert out.stderr.strip().splitlines()[-1] == "recording sent to the viewer"
        got = tmp_path / "viewer.rrd"
        want = rrread.read_all_scalars(saved)
        download(port, got, want)
        served = rrread.read_all_scalars(got)
        assert served.keys() == want.keys()
        for entity, (t, v) in want.items():
            np.testing.assert_array_equal(served[entity][1], v)
            np.testing.assert_array_equal(served[entity][0], t)
    finally:
        server.terminate()
        server.wait(10)


def test_connect_to_a_viewer_that_went_away_is_an_error(cli):
    """The viewer answers at the start and is killed during a paced run: one line, status 2.

    The run is this process's (the ``cli`` fixture): what is checked is what the command
    says and its status, and a thread kills the viewer once the run is connected to it."""
    port = free_port()
    server = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port",
                               str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    connected = []

    def kill_once_connected():
        connected.append(wait_until(lambda: connected_to(port), 60))
        time.sleep(0.5)  # into the run
        server.kill()

    killer = threading.Thread(target=kill_once_connected, daemon=True)
    try:
        assert wait_until(lambda: "127.0.0.1" in listening(port), 15)
        killer.start()
        out = cli(*PACED, "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
        killer.join(60)
    finally:
        if server.poll() is None:
            server.kill()
        server.wait(10)
    assert connected == [True] and server.returncode == -signal.SIGKILL
    err = out.stderr
    assert out.returncode == 2, err
    ours = [ln for ln in err.splitlines() if ln.startswith("telerecon:")]
    assert len(ours) == 1 and ours[0].startswith("telerecon: error: the viewer at "), err
    assert "Traceback" not in err and "recording sent" not in err and out.stdout == ""


@pytest.mark.parametrize("numba_cache", ["warm", "cold"])
def test_sigterm_during_a_saved_run_leaves_no_file(tmp_path, tmp_path_factory, numba_cache):
    env = dict(os.environ)
    if numba_cache == "cold":
        # an empty numba cache: the signal lands while numba compiles, inside callbacks that
        # swallow exceptions (as on a fresh clone), and must still stop the run
        env["NUMBA_CACHE_DIR"] = str(tmp_path_factory.mktemp("numba"))
    proc = subprocess.Popen([sys.executable, "-m", "telerecon", "run", "ideal", "--set",
                             "sim.T=400", "--save", "run.rrd"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # the recording is open (its temporary file is there) and the run is going
    assert wait_until(lambda: any(tmp_path.glob(".run.partial.rrd")), 120)
    if numba_cache == "cold":
        time.sleep(1.0)  # into the compiling (about 3 s from an empty cache)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "telerecon: interrupted" and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_a_scenario_script_keeps_serving_after_its_run(tmp_path):
    web, grpc = free_port(), free_port()
    err = tmp_path / "stderr.txt"
    proc = subprocess.Popen([sys.executable, "-m", "telerecon.scenarios.paper_fig9", "--set",
                             "sim.T=1.5", "--serve", "--web-port", str(web), "--grpc-port",
                             str(grpc)], stdout=subprocess.PIPE, stderr=err.open("w"), text=True)
    try:
        assert wait_until(lambda: "(Ctrl-C to stop)" in err.read_text() or
                          proc.poll() is not None, 120), err.read_text()
        assert proc.poll() is None, err.read_text()  # the script is done, the server is not
        assert listening(grpc) == {"127.0.0.1"}
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0 and "Traceback" not in err.read_text()
    assert "proposed" in out  # the script printed its table before serving
    assert wait_until(lambda: not listening(grpc) and not listening(web), 5)


def test_the_api_serves_until_stop():
    from telerecon import api

    web, grpc = free_port(), free_port()
    run = api.run_logged(api.scenario("ideal", {"sim.T": 3.0}),
                         viewer=api.Viewer(serve=True, web_port=web, grpc_port=grpc))
    try:
        assert run.serving and run.url.startswith(f"http://127.0.0.1:{web}/?url=")
        assert listening(grpc) == {"127.0.0.1"} and listening(web) == {"127.0.0.1"}
        assert "serving the web viewer" in run.where
    finally:
        run.stop()
    assert not run.serving
    assert wait_until(lambda: not listening(grpc) and not listening(web), 5)


def test_a_rerun_stream_half_built_by_the_signal_is_not_a_traceback():
    """The signal can land inside a RecordingStream's __init__ (seen once in a fresh
    clone's SIGTERM test): its destructor then fails, which is the interrupt's echo."""
    code = r'''
import os, signal, sys, time
import rerun as rr
from telerecon.cli import _interruptible

def fn(check):
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    except KeyboardInterrupt:
        x = rr.RecordingStream.__new__(rr.RecordingStream)  # as the signal leaves it
        del x  # its __del__ fails: it has no 'inner'
        raise

try:
    _interruptible(fn)
except KeyboardInterrupt:
    print("interrupted", file=sys.stderr)
'''
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.stderr == "interrupted\n"


# the module's last test: see the servers fixture
def test_served_data_outlives_the_run_until_ctrl_c(tmp_path, saved, servers):
    proc, web, grpc, err = servers("ctrl_c")
    try:
        (server,) = children(proc.pid)
        # its stderr's last line so far, "run done; serving ...", was written as its run
        # ended: the other tests ran since, and the rest of OUTLIVES_S is waited here
        time.sleep(max(0.0, OUTLIVES_S - (time.time() - err.stat().st_mtime)))
        # this machine only: nothing on 0.0.0.0 or ::
        assert listening(grpc) == {"127.0.0.1"} and listening(web) == {"127.0.0.1"}
        page = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10)
        assert page.status == 200 and b"<html" in page.read(4096).lower()
        got = tmp_path / "served.rrd"
        want = rrread.read_all_scalars(saved)
        download(grpc, got, want)
        served = rrread.read_all_scalars(got)
        m = len(load_scenario("ideal").config.local.methods)
        # 10 series per joint, 4 per method and joint, and e2's norm
        assert served.keys() == want.keys() and len(want) == (10 + 4 * m) * 2 + 1
        for entity, (t, v) in want.items():
            np.testing.assert_array_equal(served[entity][0], t)
            np.testing.assert_array_equal(served[entity][1], v)
        assert len(want["/remote/q/a"][0]) == 300  # 3 s, every 10th step
        assert len(rrread.read_strips(got, "world/proposed")) == 300
        assert any("first sample" in text for _, _, text in rrread.read_text_logs(got, "events"))
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(15)
    text = err.read_text()
    assert code == 0, text
    assert "Traceback" not in text
    # the URL is said once, on the first line; the second says the run is done
    url = f"http://127.0.0.1:{web}/"
    lines = text.splitlines()
    assert text.count(url) == 1 and lines[0].startswith(f"telerecon: web viewer at {url}"), text
    assert "serving the web viewer above (Ctrl-C to stop)" in lines[1], text
    assert lines[-1] == "telerecon: stopped serving", text
    assert wait_until(lambda: not alive(server), 5)
    assert not listening(grpc) and not listening(web)
