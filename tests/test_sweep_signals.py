"""A sweep and its pool workers under SIGKILL and Ctrl-C: real processes, real signals.

The workers must end with their parent, Ctrl-C must stop the sweep at once
(not after the running tasks) and leave what is done readable, and a sweep started
again must give the same table, bit for bit, as one never interrupted (so no row
twice).
"""

import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pyarrow.parquet as pq
import pytest

from telerecon import sweeps as sw

pytestmark = pytest.mark.process

# 6 seeds with a disturbance: 6 plant trajectories, 6 tasks of 0.3 s each (0.5 s at
# T = 30, which only made each of the five sweeps below longer): the kill lands within
# 20 ms of the first part, with 5 tasks left on 2 workers
ARGS = ["sweep", "compare", "--grid", "channel.delay=0.5,1", "--seeds", "6", "--set",
        "sim.T=15", "--set", "disturbance.amplitude=0.02"]


def _table(out):
    """Every column but the wall time, rows in a fixed order."""
    rows = sw.read_results(out).to_pylist()
    for r in rows:
        del r["elapsed_s"]
    return sorted(rows, key=lambda r: (r["case_id"], r["method"]))


@pytest.fixture(scope="module")
def uninterrupted(cli, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "res.parquet"
    p = cli(*ARGS, "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    return _table(out)


def _start(out, *extra):
    return subprocess.Popen([sys.executable, "-m", "telerecon", *ARGS, "--out", str(out),
                             "--workers", "2", *extra], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _running(p: psutil.Process) -> bool:
    try:
        return p.status() != psutil.STATUS_ZOMBIE  # a zombie has ended; only its entry is left
    except psutil.NoSuchProcess:
        return False


def _left_after(kids, seconds=5.0):
    """The processes of ``kids`` still running ``seconds`` from now (killed, then listed)."""
    t0 = time.perf_counter()
    while any(_running(k) for k in kids) and time.perf_counter() - t0 < seconds:
        time.sleep(0.01)
    left = [k for k in kids if _running(k)]
    names = []
    for k in left:  # a failing run must not leave them behind either
        try:
            names.append(" ".join(k.cmdline())[:120])
            k.kill()
        except psutil.NoSuchProcess:
            pass
    return names


def _workers_once_a_part_is_written(proc, out):
    parent = psutil.Process(proc.pid)
    deadline = time.time() + 300
    while time.time() < deadline:
        kids = parent.children(recursive=True)
        if len(kids) >= 2 and list(out.glob("part-*.parquet")):
            return kids
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.02)
    raise AssertionError("no worker pool and no part within 300 s")


def test_sigkill_ends_the_workers_and_resume_is_exact(cli, tmp_path, uninterrupted):
    out = tmp_path / "res.parquet"
    proc = _start(out)
    kids = _workers_once_a_part_is_written(proc, out)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    t0 = time.perf_counter()
    left = _left_after(kids)
    print(f"workers gone {time.perf_counter() - t0:.3f} s after the parent's SIGKILL")
    assert not left, f"workers outlived their SIGKILLed parent: {left}"
    parts = len(list(out.glob("part-*.parquet")))
    assert 1 <= parts < 6, "the sweep finished before it could be killed"
    for f in out.glob("part-*.parquet"):
        pq.read_table(f)  # every part is a whole file, even the one written at the kill
    p = cli(*ARGS, "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert f"{6 - parts} task(s) run now, {parts} already there" in p.stderr
    assert _table(out) == uninterrupted


def _ctrl_c(proc):
    """SIGINT to the sweep's process group, as Ctrl-C in a terminal sends it; seconds to exit."""
    t0 = time.perf_counter()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    return time.perf_counter() - t0, err


# The Ctrl-C tests wait on the pool's CPU time (not the wall clock) and bound only the
# exit, as the SIGKILL test above bounds its workers' end: measured 0.3-0.8 s against the
# 4 s below on this 2-core machine at load 2 to 5.  Nothing in them is deadline-sensitive:
# they share the machine with the other tests (marked process, not realtime).
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_ctrl_c_does_not_wait_for_the_running_tasks(tmp_path, executor):
    # two tasks of about 9 s each (300 s of plant, 4 delays x 3 methods): a sweep that
    # lets its running tasks finish takes seconds more than the bound below.  The local
    # pool runs both at once; Dask one, on one worker (a second worker would only be
    # another process to start: Dask may queue both tasks on one worker anyway)
    out = tmp_path / "res.parquet"
    workers = "2" if executor == "local" else "1"
    proc = subprocess.Popen([sys.executable, "-m", "telerecon", "sweep", "compare", "--seeds",
                             "2", "--set", "sim.T=300", "--grid", "channel.delay=0.5,1,1.5,2",
                             "--workers", workers, "--executor", executor, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    parent = psutil.Process(proc.pid)
    # the workers are inside a task: they have used more CPU than starting takes (a forked
    # local worker starts warm; a Dask worker first imports telerecon and loads its
    # kernels)
    busy, running = (1.0, 2) if executor == "local" else (3.0, 1)
    deadline = time.time() + 300
    while time.time() < deadline:
        kids = parent.children(recursive=True)
        try:
            cpu = sorted(sum(k.cpu_times()[:2]) for k in kids)
        except psutil.NoSuchProcess:
            continue
        if len(cpu) >= running and cpu[-running] > busy:
            break
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    assert proc.poll() is None
    took, err = _ctrl_c(proc)
    print(f"Ctrl-C to exit, {executor} tasks running: {took:.2f} s")
    # the bound is 2 s; 4 s leaves room for a loaded 2-core machine
    assert took < 4.0, (took, err)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    assert not _left_after(kids)
    assert len(list(out.glob("part-*"))) < 2, "both tasks were done before the Ctrl-C"
    assert not list(out.glob(".*partial*"))


def test_ctrl_c_keeps_what_is_done_and_resume_is_exact(cli, tmp_path, uninterrupted):
    out, csv = tmp_path / "res.parquet", tmp_path / "res.csv"
    proc = _start(out, "--csv", str(csv))
    kids = _workers_once_a_part_is_written(proc, out)
    took, err = _ctrl_c(proc)
    print(f"Ctrl-C to exit: {took:.2f} s")
    assert took < 4.0, (took, err)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    assert "run the same command again" in err, err
    assert not _left_after(kids)
    parts = len(list(out.glob("part-*.parquet")))
    assert 1 <= parts < 6, "the sweep finished before it could be interrupted"
    assert not list(out.glob(".*partial*"))
    # what is done is readable, and in the CSV too (a header and a line per row)
    rows = sw.read_results(out).to_pylist()
    assert 0 < len(rows) < len(uninterrupted)
    assert csv.read_text().count("\n") == len(rows) + 1
    p = cli(*ARGS, "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert f"{6 - parts} task(s) run now, {parts} already there" in p.stderr
    assert _table(out) == uninterrupted


def test_without_the_kernels_signal_the_watch_thread_ends_an_orphan(tmp_path):
    """The portable fallback: a worker whose parent dies notices within a poll or two."""
    pidfile = tmp_path / "child.pid"
    code = textwrap.dedent(f"""
        import os, time
        from telerecon.sweeps import _worker_init
        parent = os.getpid()
        child = os.fork()
        if child == 0:
            _worker_init(parent, deathsig=False)
            while True:
                time.sleep(0.05)
        open({str(pidfile)!r}, "w").write(str(child))
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code])
    deadline = time.time() + 60
    while not (pidfile.is_file() and pidfile.read_text()) and time.time() < deadline:
        time.sleep(0.02)
    child = psutil.Process(int(pidfile.read_text()))
    assert _running(child)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    t0 = time.perf_counter()
    while _running(child) and time.perf_counter() - t0 < 5:
        time.sleep(0.01)
    print(f"orphan gone after {time.perf_counter() - t0:.2f} s (poll every "
          f"{sw.PARENT_POLL_S} s)")
    assert not _running(child)
