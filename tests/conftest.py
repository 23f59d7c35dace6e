from __future__ import annotations

import contextlib
import ctypes
import io
import multiprocessing.process
import subprocess
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:  # numpy, MuJoCo and the config imported where used (see _mujoco_imported)
    import numpy as np

    from telerecon.config import Config

# pytest rewrites every test module's asserts on import, and caches the result in
# __pycache__ only where bytecode may be written: on a machine that sets
# PYTHONDONTWRITEBYTECODE (this one does) each worker of each session rewrote all
# of tests/ again, 2-3 s of every start.  The Makefile compiles the package's own
# bytecode for the same reason; here the flag is lifted for this process only (the
# processes the tests start keep the machine's setting).
sys.dont_write_bytecode = False


@pytest.fixture(scope="session", autouse=True)
def _mujoco_imported():
    """MuJoCo's first import probes GLFW in a child process: here, before the guard below
    (a session fixture comes before it), and not at import: pytest-xdist's controller,
    which runs no test, loads this file before it starts the workers.  So does
    matplotlib's font cache where the machine has none yet (``fc-list``: a bare machine's
    ``make test-fast`` failed the first unmarked test that drew a figure)."""
    import matplotlib.font_manager  # noqa: F401
    import mujoco  # noqa: F401


@pytest.fixture(autouse=True)
def _unmarked_tests_start_no_process(request, monkeypatch):
    """The pyramid's guard: a test that starts a real process (subprocess, a pool worker,
    a live node, the Rerun SDK's ``rerun rrd`` tool) must be marked ``process``
    (pyproject's markers), so that ``make test-fast`` (``-m "not process and not
    realtime and not slow"``) leaves it out.  An unmarked test that starts one fails
    here, naming itself."""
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
    from telerecon.config import Config, apply_overrides

    return apply_overrides(Config(), {"sim.T": 6.0, "sim.gravity": 0.0, "channel.delay": 1.0,
                                      "local.Kp": 1.0})


@pytest.fixture
def rng() -> np.random.Generator:
    import numpy as np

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
    import numpy as np

    from telerecon.engine import observe

    a = observe(cfg, remote)
    b = observe(cfg, remote, chunk=chunk)
    np.testing.assert_array_equal(a.x1[method], b.x1[method])
    np.testing.assert_array_equal(a.x2[method], b.x2[method])
    np.testing.assert_array_equal(a.params[method], b.params[method])
    assert np.any(a.params[method][-1] != a.params[method][0])  # it identified


def lockstep_in_threads(source: str, sets: list[str], tmp, save_local=None,
                        on_start=None) -> dict:
    """``telerecon live SOURCE SETS --lockstep --headless --json``'s object, its three nodes
    (remote, link, local) run as threads of this process over real loopback sockets.

    They are the objects the three processes build (``telerecon.live``'s ``cmd_remote``,
    ``cmd_link``, ``cmd_local``) with the files ``run_live`` gives them, each warmed
    up, run for sim.T's steps and scored by ``score_live``; only the processes, the
    READY/GO handshake and the statistics' JSON lines on stdout are left out (the
    statistics go through ``json`` as they would).  Lockstep waits on no clock, so the
    threads give the numbers the processes give; tests/test_lockstep.py keeps one run
    through the processes themselves.  ``save_local``: the local node's part of the
    recording (what ``live --save`` merges with the remote's), saved there.  ``on_start``:
    called with the three nodes (remote, local, relay), warmed up, before they run.
    """
    import json
    import threading
    from pathlib import Path

    from telerecon.channel import realtime as rt
    from telerecon.channel.relay import Relay
    from telerecon.cli import _json_safe
    from telerecon.config import load_scenario, parse_set
    from telerecon.live import HOST, _finish_logger, _part_logger, _steps
    from telerecon.livescore import score_live
    from telerecon.local.node import LocalNode
    from telerecon.remote.live import RemoteNode

    assert all(a == "--set" for a in sets[::2]), sets
    cfg = load_scenario(source, parse_set(sets[1::2])).config
    tmp = Path(tmp)
    up, down, remote_l, local_l = rt.free_udp_ports(HOST, 4)
    relay = Relay(cfg, ((HOST, up), (HOST, remote_l)), ((HOST, down), (HOST, local_l)),
                  lockstep=True, packet_log=str(tmp / "relay"))
    remote = RemoteNode(cfg, (HOST, remote_l), (HOST, down), lockstep=True,
                        truth=str(tmp / "truth.f64"), cmd_log=str(tmp / "commands.f64"))
    logger, rec = _part_logger(cfg, "local", str(save_local) if save_local else None, None,
                               None, True)
    local = LocalNode(cfg, (HOST, local_l), (HOST, up), lockstep=True,
                      estimates=str(tmp / "estimates.f64"), rx_log=str(tmp / "states.f64"),
                      logger=logger)
    steps = _steps(cfg, None)
    errors: list[BaseException] = []
    done = threading.Event()

    def stop() -> bool:
        return done.is_set()

    def life(run) -> None:
        try:
            run()
        except BaseException as e:  # noqa: BLE001  (raised again below, in the test)
            errors.append(e)
            done.set()

    try:
        for node in (remote, local):
            node._warm_up()  # warm_up's numeric part (not gc.freeze: this is pytest's process)
        if on_start is not None:
            on_start(remote, local, relay)
        threads = [threading.Thread(target=life, args=(lambda: relay.run(stop, steps),)),
                   threading.Thread(target=life, args=(lambda: remote.run(steps, stop),)),
                   threading.Thread(target=life, args=(lambda: local.run(steps, stop),))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(600)
        assert not any(t.is_alive() for t in threads), "a lockstep thread never ended"
        if errors:
            raise errors[0]
        remote.write_meta(str(tmp / "truth.f64") + ".json")
        local.write_meta(str(tmp / "estimates.f64") + ".json")
        stats = [json.loads(json.dumps(s.stats())) for s in (remote, local, relay)]
    finally:
        done.set()
        for node in (remote, local, relay):
            node.close()
        _finish_logger(logger, rec)
    out = score_live(cfg, tmp, *stats, True)
    return json.loads(json.dumps(_json_safe(out)))


def pytest_ignore_collect(collection_path, config):
    """``make test``'s second part, ``-m realtime``, need not import and collect every
    test module to find the realtime ones (about 4 s of each run): a module whose text
    never names the marker (``mark.realtime``: the word alone is also a metrics key and a
    module's name, in 11 modules with no realtime test) holds none.  Any other selection
    collects everything."""
    if (config.getoption("markexpr", "") == "realtime" and collection_path.suffix == ".py"
            and collection_path.name.startswith("test_")):
        return "mark.realtime" not in collection_path.read_text() or None
    return None


#: seconds each file's tests took in ``make test``'s non-realtime part (their durations
#: summed: load 0.4-0.8, 21 Dec 2026, 14:10, with tests/test_logproc.py), for the files
#: over a second.  pytest-xdist hands out whole files (``--dist loadfile``) in the
#: order of their number of tests, which put files of a few slow tests last
#: (test_properties, test_legends, test_histogram; test_serve and test_lockstep in the whole
#: run): one worker still ran them while the other had nothing left.  Longest first, the
#: two finish together (0.6 s apart in that run).
FILE_SECONDS = {
    "test_lockstep.py": 23.0, "test_serve.py": 17.3, "test_sweep_signals.py": 13.7,
    "test_console_process.py": 12.1, "test_sweep.py": 10.9, "test_memory.py": 10.8,
    "test_logproc.py": 10.5, "test_report.py": 10.1, "test_fast_tick.py": 10.0,
    "test_wheel.py": 8.8, "test_multicase_property.py": 7.7, "test_jit.py": 7.5,
    "test_live.py": 5.8, "test_rerun.py": 5.8, "test_adaptive_mjcf.py": 5.3,
    "test_imports.py": 4.4, "test_api.py": 4.4, "test_arms.py": 4.4,
    "test_adaptive_consistent.py": 3.5, "test_adaptive.py": 2.9, "test_properties.py": 2.3,
    "test_packets.py": 2.2, "test_cli.py": 2.1, "test_rough_edges.py": 1.9,
    "test_summary.py": 1.6, "test_plugin_faults.py": 1.4, "test_clocksync.py": 1.3,
    "test_live_supervisor.py": 1.3, "test_declared_deps.py": 1.2, "test_pipeline.py": 1.2,
    "test_remote_loop.py": 1.2, "test_params_log.py": 1.2, "test_nominal_mjcf.py": 1.1,
    "test_histogram.py": 1.1, "test_report_rules.py": 1.1,
}


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # xdist's order by number of tests: ours
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    """Files longest first (FILE_SECONDS), the others after them by their number of tests
    (xdist's own order); a file's tests keep their order and stay together."""
    count: dict[str, int] = {}
    for item in items:
        count[item.path.name] = count.get(item.path.name, 0) + 1
    items.sort(key=lambda it: (-FILE_SECONDS.get(it.path.name, 0.0), -count[it.path.name]))


_CLOCK_GETTIME = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int64, ctypes.c_void_p)


#: the run a live side's loggers are fed in tests/test_logthread.py and test_logproc.py
LOGGED_SETS = {"sim.T": 2.0, "channel.delay": 0.5, "sim.gravity": 0.0,
               "local.methods": ["proposed", "hold"]}


@pytest.fixture(scope="module")
def logged_run():
    """2 s of ``ideal`` (d = 0.5 s, g = 0, LOGGED_SETS): its config, the remote's and the
    local side's chunks."""
    from telerecon.config import load_scenario
    from telerecon.engine import observe
    from telerecon.remote.pipeline import RemotePipeline

    cfg = load_scenario("ideal", LOGGED_SETS).config
    remote = RemotePipeline(cfg).step(cfg.steps)
    return cfg, remote, observe(cfg, remote)


def same_scalars(a, b) -> None:
    """The two recordings ``a`` and ``b`` hold the same scalar series, time and value
    (ten at least)."""
    import numpy as np

    from telerecon import rrread

    sa, sb = rrread.read_all_scalars(a), rrread.read_all_scalars(b)
    assert sa.keys() == sb.keys() and len(sa) >= 10
    for e, (ta, va) in sa.items():
        np.testing.assert_array_equal(ta, sb[e][0], err_msg=e)
        np.testing.assert_array_equal(va, sb[e][1], err_msg=e)


class ChunkLogger:
    """A remote node's logger that keeps copies of the chunks it is handed, in order."""

    def __init__(self) -> None:
        self.chunks = []

    def on_remote(self, k0, chunk) -> None:
        self.chunks.append((k0, {f: v.copy() for f, v in chunk.arrays().items()}))

    def on_remote_parts(self, k0, m, build) -> None:  # (a QueuedLogger builds it later)
        chunk = build()
        assert len(chunk.t) == m
        self.on_remote(k0, chunk)


class StandInClock:
    """A monotonic clock that reads 1000 s, then ``step_ns`` more at every reading, for a
    compiled tick loop and its Python twin at once (tests/test_remote_loop.py,
    tests/test_local_loop.py): :meth:`seconds` stands in for ``realtime.clock``,
    :meth:`address` is a C ``clock_gettime`` the compiled loop calls in libc's place.
    ``i`` counts the readings."""

    def __init__(self, step_ns: int) -> None:
        self.step_ns = step_ns
        self.i = 0
        self._c = None

    def ns(self) -> int:
        self.i += 1
        return 1_000_000_000_000 + self.i * self.step_ns

    def seconds(self) -> float:
        return self.ns() / 1e9  # time.monotonic's float: the ns divided by 1e9

    def _gettime(self, _clock_id: int, ts: int) -> int:
        arr = (ctypes.c_int64 * 2).from_address(ts)
        arr[0], arr[1] = divmod(self.ns(), 1_000_000_000)
        return 0

    def address(self) -> int:
        """The C function's address (the callback kept alive with this object)."""
        if self._c is None:
            self._c = _CLOCK_GETTIME(self._gettime)
        return ctypes.cast(self._c, ctypes.c_void_p).value
