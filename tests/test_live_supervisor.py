"""telerecon.supervisor in process: no child outlives the block, or its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from telerecon import supervisor
from telerecon.channel.realtime import LiveError

linux = pytest.mark.skipif(not sys.platform.startswith("linux"),
                           reason="PR_SET_PDEATHSIG is Linux's")

#: a child that says READY, ignores SIGTERM and sleeps: only SIGKILL ends it
STUBBORN = ("import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print('READY', flush=True); sys.stdin.readline(); time.sleep(60)")
#: a child of the protocol: READY, waits for GO, prints its statistics
POLITE = ("import json, sys; print('READY', flush=True); line = sys.stdin.readline(); "
          "print(json.dumps({'go': line.split()}), flush=True)")


def _alive(pid: int) -> bool:
    """Whether ``pid`` still runs.  A zombie does not: it has exited, and only waits for
    whoever adopted it to reap it (this machine's init takes about a second)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    if sys.platform.startswith("linux"):
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return False
        return state not in ("Z", "X")
    return True


def _gone(pid: int, within: float) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.process
def test_the_protocol_ready_go_and_the_statistics():
    with supervisor.Supervisor(grace=1.0) as sup:
        a = sup.start("a", [sys.executable, "-c", POLITE])
        b = sup.start("b", [sys.executable, "-c", POLITE])
        sup.ready(30)
        sup.go(12.5)
        assert a.finish(10) == {"go": ["GO", "12.5"]} and b.finish(10)["go"][1] == "12.5"


@pytest.mark.process
def test_an_error_in_the_block_ends_every_child_even_one_that_ignores_sigterm():
    # three stubborn children: the grace runs out for them all, and it is one grace
    # period in all (each waited a grace of its own in turn: 3 x 0.5 s)
    with pytest.raises(RuntimeError), supervisor.Supervisor(grace=0.5) as sup:
        kids = [sup.start(f"k{i}", [sys.executable, "-c", STUBBORN]) for i in range(3)]
        sup.ready(30)
        t0 = time.monotonic()
        raise RuntimeError("boom")
    stopped_in = time.monotonic() - t0
    for k in kids:
        assert k.proc.returncode == -signal.SIGKILL  # the grace ran out: its group was killed
        assert k.proc.stdout.closed
    assert 0.5 <= stopped_in < 1.0


@pytest.mark.process
def test_a_child_that_dies_before_ready_is_one_live_error_with_its_last_line():
    with pytest.raises(LiveError, match="did not start: no such port"), \
            supervisor.Supervisor(grace=0.5) as sup:
        sup.start("x", [sys.executable, "-c", "import sys; sys.exit('no such port')"])
        sup.ready(30)


@pytest.mark.process
def test_stop_between_readies_is_a_keyboard_interrupt_and_leaves_nothing():
    with pytest.raises(KeyboardInterrupt), supervisor.Supervisor(grace=0.2) as sup:
        k = sup.start("k", [sys.executable, "-c", STUBBORN])
        sup.ready(30, stop=lambda: True)
    assert k.proc.poll() is not None


@pytest.mark.process
@linux
def test_a_child_dies_with_its_parent_even_when_the_parent_is_sigkilled():
    # the parent starts the child through dies_with_this_process and is then SIGKILLed:
    # it runs no cleanup, the kernel signals the child
    code = ("import subprocess, sys, time; from telerecon import supervisor; "
            "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], "
            "preexec_fn=supervisor.dies_with_this_process()); "
            "print(p.pid, flush=True); time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = None
    try:
        child = int(parent.stdout.readline())
        assert _alive(child)
        parent.kill()
        parent.wait()
        assert _gone(child, 10)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        parent.stdout.close()
        if child is not None and _alive(child):  # the test failed: leave nothing behind
            os.kill(child, signal.SIGKILL)


def test_no_hook_where_the_os_has_none(monkeypatch):
    monkeypatch.setattr(supervisor, "_PRCTL", None)
    assert supervisor.dies_with_this_process() is None
