"""The tick thread's scheduler slice (channel/realtime.py ``short_slice``), on this kernel.

Read back from the kernel (``sched_getattr``), in threads of their own: the thread that
asks gets the slice, keeps its policy and nice value; the others keep theirs.  And the
lockstep parent's prefetch of scoring's imports (telerecon/live.py) runs at SCHED_IDLE
and is put back to SCHED_OTHER when the run ends, the thread that starts it keeping its
own policy; a process that may not put it back does not prefetch.
"""

import os
import threading

import pytest

from telerecon.channel import realtime as rt
from telerecon.live import _Prefetch


def _in_thread(fn):
    out = []
    t = threading.Thread(target=lambda: out.append((fn(), rt.sched_attr(),
                                                    threading.get_native_id())))
    t.start()
    t.join(10)
    return out[0]


@pytest.mark.skipif(rt.sched_attr() is None, reason="no sched_getattr here")
def test_the_thread_that_asks_gets_the_short_slice_and_keeps_its_policy_and_nice():
    main_before = rt.sched_attr()

    before = []

    def ask():
        os.setpriority(os.PRIO_PROCESS, 0, 5)  # this thread's nice (Linux: per thread)
        # a long slice first (a thread starts with its creator's, which an in-process
        # node's warm-up may have made short): the call must change it
        before.append(rt.short_slice(3_000_000))
        return rt.short_slice()

    got, attr, _ = _in_thread(ask)
    if got is None:  # a kernel that keeps no slice of a task's own (before 6.12)
        assert before == [None] and attr[5] == main_before[5]
        return
    assert before == [3000.0]
    assert got == rt.TICK_SLICE_NS / 1000.0 == attr[5] / 1000.0
    assert attr[1] == os.SCHED_OTHER and attr[3] == 5  # policy and nice as they were
    assert rt.sched_attr() == main_before  # only the thread that asked


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="no SCHED_IDLE")
def test_a_thread_under_another_policy_is_left_as_it_is():
    def ask():
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return rt.short_slice()

    got, attr, _ = _in_thread(ask)
    assert got is None and attr[1] == os.SCHED_IDLE


@pytest.mark.skipif(not _Prefetch.may_restore(), reason="may not restore a SCHED_IDLE thread")
def test_the_scoring_prefetch_runs_at_idle_priority_and_is_put_back_when_the_run_ends():
    import time

    before = os.sched_getscheduler(0)
    started, gate = threading.Event(), threading.Event()
    p = _Prefetch(work=lambda: (started.set(), gate.wait(10)))
    assert started.wait(10)
    tid = p._thread.native_id
    assert p.policy == os.SCHED_IDLE == os.sched_getscheduler(tid)
    assert os.sched_getscheduler(0) == before  # the caller's thread kept its own
    ender = threading.Thread(target=p.end)  # end() puts it back, then joins it
    ender.start()
    t0 = time.monotonic()
    while os.sched_getscheduler(tid) != os.SCHED_OTHER and time.monotonic() - t0 < 10:
        time.sleep(0.001)
    assert os.sched_getscheduler(tid) == os.SCHED_OTHER
    gate.set()
    ender.join(10)
    assert p.restored and not p._thread.is_alive() and not ender.is_alive()


def test_the_scoring_prefetch_imports_what_scoring_needs():
    import sys

    _Prefetch().end()
    for m in ("telerecon.metrics", "telerecon.engine", "telerecon.channel.relay",
              "telerecon.local.node", "telerecon.remote.live"):
        assert m in sys.modules


@pytest.mark.process
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root, to drop it in a child")
def test_a_process_that_may_not_restore_the_priority_does_not_prefetch():
    import subprocess
    import sys

    # the child gives up root (and with it CAP_SYS_NICE), RLIMIT_NICE 0: the kernel refuses
    # (imported first: the interpreter's own files may be root's alone)
    child = ("import os, resource; from telerecon.live import _Prefetch; "
             "resource.setrlimit(resource.RLIMIT_NICE, (0, 0)); "
             "os.setgid(65534); os.setuid(65534); print(_Prefetch.may_restore())")
    r = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
    assert _Prefetch.may_restore()  # this process (root) may
