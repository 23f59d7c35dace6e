import contextlib
import io
import multiprocessing.process
import subprocess
from dataclasses import dataclass

import mujoco  # noqa: F401  (its first import probes GLFW in a child process: here, before the guard)
import numpy as np
import pytest

from telerecon.config import Config, apply_overrides


@pytest.fixture(autouse=True)
def _unmarked_tests_start_no_process(request, monkeypatch):
    """The pyramid's guard: a test that starts a real process (subprocess, a pool worker,
    a live node, the Rerun SDK's ``rerun rrd`` tool) must be marked ``process``
    (pyproject's markers), so that ``make test-fast`` (``-m "not process and not
    realtime"``) leaves it out.  An unmarked test that starts one fails here, naming
    itself."""
    if request.node.get_closest_marker("process"):
        return
    who = request.node.nodeid

    def execute_child(self, args, *rest, **kw):
        raise AssertionError(f"{who} starts a process ({args!r:.200}): mark it "
                             "@pytest.mark.process")

    def start(self):
        raise AssertionError(f"{who} starts a worker process: mark it @pytest.mark.process")

    monkeypatch.setattr(subprocess.Popen, "_execute_child", execute_child)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", start)


@pytest.fixture
def tmp_path(tmp_path_factory):
    """A fresh empty directory per test, with a short name (``t0``, ``t1``...).

    Error messages echo a path whole up to ECHO_MAX (80) characters, and tests
    compare them whole: pytest's own ``tmp_path`` (the test's name under the base
    directory) left a few characters to spare, and under pytest-xdist (one more
    level, ``popen-gwN``) it passed the limit."""
    return tmp_path_factory.mktemp("t")


@pytest.fixture
def short_cfg() -> Config:
    """The compare setting on a 6 s horizon, without gravity."""
    return apply_overrides(Config(), {"sim.T": 6.0, "sim.gravity": 0.0, "channel.delay": 1.0,
                                      "local.Kp": 1.0})


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@dataclass
class Ran:
    """What ``telerecon ARGS`` did, run in this process: the shape of a CompletedProcess."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(*args: str) -> Ran:
    """``telerecon.cli.main(args)`` in this process, its stdout and stderr captured.

    The command line's contract (status 2 and one stderr line for bad input)
    is ``main``'s; the few tests that need a real process (the exit status as
    the shell sees it, signals, ``python -m telerecon``) start one.
    """
    from telerecon.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return Ran(code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def cli():
    return run_cli


def assert_observe_chunking_invariant(cfg: Config, remote, chunk: int, method: str) -> None:
    """``method`` observing ``remote`` in one chunk and in chunks of ``chunk`` steps gives the
    same x1, x2 and params bit for bit, and it identified something (its params moved)."""
    from telerecon.engine import observe

    a = observe(cfg, remote)
    b = observe(cfg, remote, chunk=chunk)
    np.testing.assert_array_equal(a.x1[method], b.x1[method])
    np.testing.assert_array_equal(a.x2[method], b.x2[method])
    np.testing.assert_array_equal(a.params[method], b.params[method])
    assert np.any(a.params[method][-1] != a.params[method][0])  # it identified
