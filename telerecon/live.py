"""Live mode: ``telerecon remote``, ``local``, ``link`` as processes, and ``live`` wiring them.

``telerecon live SCENARIO`` starts the three on loopback (free ports), lets
them run ``sim.T`` seconds of wall-clock time (or, ``--lockstep``, as fast as
the relay clocks them), tears them down on exit, on error and on Ctrl-C, and
scores the run: the local side's estimates against the remote's true
trajectory, aligned on their time stamps after the run (the local process
never reads the truth), with the same :class:`~telerecon.metrics.MethodScore`
as ``telerecon run``.

Start-up handshake (``--control``, used by ``live``): a process prints
``READY`` on stdout once it is built and bound, waits for a line ``GO
<epoch>`` on stdin (the shared clock's time of tick 0) and, when it ends,
prints its statistics as one JSON line.  Without ``--control`` a process
starts at once (tick 0 = now) and prints its statistics with ``--json``.

This module is the commands and their wiring: what each process is given
(its arguments, ports and files) and in what order it is started and
stopped.  Starting, watching and stopping processes is
:mod:`telerecon.supervisor`'s (with both sides of the handshake); scoring
the files they wrote is :mod:`telerecon.livescore`'s.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from telerecon.channel import realtime as rt
from telerecon.config import Config, ConfigError, Scenario
from telerecon.livescore import aligned, estimate_methods, layouts, lazy_imports, score_live
from telerecon.supervisor import Stop, Supervisor, handshake

#: how long ``live`` waits for its three processes to be built (a cold numba cache compiles)
READY_TIMEOUT_S = 180.0
#: what ``live`` waits beyond sim.T for the remote and the local side to finish
FINISH_MARGIN_S = 30.0
#: the wall-clock time between GO and tick 0, for the GO lines to reach every process
GO_LEAD_S = 0.3
HOST = "127.0.0.1"
#: how long a process ``live`` stops has to end after SIGTERM before its group is SIGKILLed
STOP_GRACE_S = 5.0


class _Prefetch:
    """Scoring's imports (numba's among them, 0.2 to 0.4 s of CPU) on a thread at the
    lowest priority (SCHED_IDLE), started with a lockstep run; :meth:`end` gives the
    thread back its normal priority, then joins it.

    A lockstep run is a CPU-bound chain of three processes on the machine's cores: the
    same imports on a thread of normal priority took as long from the run as they saved
    after it.  At SCHED_IDLE they take only what the chain leaves idle (a fifth of two
    cores), and scoring after the run no longer waits for them.  A SCHED_IDLE thread on
    cores other work keeps busy would wait as long as that work lasts, so the thread is
    put back to SCHED_OTHER when the run ends; the kernel lets a process do that only
    with CAP_SYS_NICE or an RLIMIT_NICE that allows nice 0, and without either there is
    no prefetch (:meth:`may_restore` asks it).  The caller joins the thread before it
    scores, so no module is imported by two threads at once."""

    def __init__(self, work=None) -> None:
        self._work = work or lazy_imports
        self._lock = threading.Lock()
        self._ended = False
        self.policy: int | None = None  # what the thread ran under (tests/test_slice.py)
        self.restored = False
        self._thread = threading.Thread(target=self._fetch, name="prefetch-scoring",
                                        daemon=True)
        self._thread.start()

    def _fetch(self) -> None:
        with self._lock:  # not after end(): nothing would put it back
            if not self._ended:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
                    self.policy = os.SCHED_IDLE
        with contextlib.suppress(Exception):  # scoring imports them again, and says why
            self._work()

    def end(self) -> None:
        with self._lock:
            self._ended = True
            if self.policy == os.SCHED_IDLE and self._thread.is_alive():
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(self._thread.native_id, os.SCHED_OTHER,
                                          os.sched_param(0))
                    self.restored = True
        self._thread.join()

    @staticmethod
    def may_restore() -> bool:
        """Whether this process may put a SCHED_IDLE thread back to SCHED_OTHER (Linux's
        can_nice: CAP_SYS_NICE, which root in a container may lack, or RLIMIT_NICE >= 20):
        asked of the kernel by a thread of its own that tries it and ends."""
        if not hasattr(os, "SCHED_IDLE"):
            return False
        out = []

        def probe() -> None:
            try:
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                out.append(True)
            except OSError:
                pass

        t = threading.Thread(target=probe, name="may-restore")
        t.start()
        t.join()
        return bool(out)


# ---------------------------------------------------------------------- one process


def _part_logger(cfg: Config, name: str, save: str | None, connect: str | None,
                 recording_id: str | None, blueprint_too: bool):
    """A Rerun logger of one side's data into the shared recording (or None), on a logging
    thread of this process: what a live process's logging process runs
    (:mod:`telerecon.logproc`), and the in-process tests."""
    if not (save or connect):
        return None, None
    import rerun as rr

    from telerecon.api import LIVE_INTERVAL_S
    from telerecon.engine import Case
    from telerecon.rrlog import RerunLogger, blueprint, joint_names
    from telerecon.sinks import APP_ID

    case = Case("", {}, cfg)
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or f"{name}-{os.getpid()}")
    bp = blueprint([case], joint_names(cfg)) if blueprint_too else None
    if save:
        rec.save(save, default_blueprint=bp)
    else:
        rec.connect_grpc(connect, default_blueprint=bp)
    from telerecon.logthread import off_the_tick

    # the logging thread's (telerecon/logthread.py): the ticks never wait for Rerun
    return off_the_tick(RerunLogger(rec, [case], interval_s=LIVE_INTERVAL_S)), rec


def _process_logger(cfg: Config, name: str, args):
    """A live process's logger in a process of its own (:mod:`telerecon.logproc`), or None
    without ``--save`` and ``--connect``."""
    if not (args.save or args.connect):
        return None
    from telerecon.logproc import ProcessLogger

    return ProcessLogger(cfg, name, args.save, args.connect,
                         args.recording_id or f"{name}-{os.getpid()}", not args.control)


def _finish_logger(logger, rec) -> None:
    if logger is not None:
        logger.flush()
        with contextlib.suppress(Exception):
            rec.flush(timeout_sec=10)
        rec.disconnect()


def _steps(cfg: Config, duration: float | None) -> int:
    T = cfg.sim.T if duration is None else duration
    return max(1, round(T / cfg.sim.dt))


def _emit(stats: dict, args) -> None:
    if getattr(args, "control", False) or getattr(args, "json", False):
        print(json.dumps(stats), flush=True)


def _run_node(args, cfg: Config, name: str, build, data_file: str | None,
              on_close=lambda: None) -> int:
    """Build a side's node (``build(logger)``), warm it up, wait for GO, run it, and
    report: the one life of ``telerecon remote`` and ``telerecon local``."""
    logger = _process_logger(cfg, name, args)
    node = None
    try:
        node = build(logger)
        node.warm_up()
        if logger is not None:
            logger.ready()
        # before the handler: a signal while waiting for GO ends the process at once
        node.epoch = handshake(args.control, getattr(args, "control_fd", None))
        with Stop() as stop:
            node.run(_steps(cfg, args.duration), stop)
        if data_file:
            node.write_meta(data_file + ".json")
        stats = node.stats()
    finally:
        on_close()
        if node is not None:
            node.close()
        if logger is not None:
            logger.flush()
    if logger is not None:  # what the logging process dropped, if anything: said at the end
        stats["logging"] = logger.stats()
        note = logger.report(name)
        if note:
            print(note, file=sys.stderr, flush=True)
    _emit(stats, args)
    return 0


def cmd_remote(args, sc: Scenario) -> int:
    from telerecon.remote.live import RemoteNode

    cfg = sc.config
    listen = rt.parse_address(args.listen, "--listen")
    peer = rt.parse_address(args.peer, "--peer")
    return _run_node(args, cfg, "remote", lambda logger: RemoteNode(
        cfg, listen, peer, lockstep=args.lockstep, truth=args.truth,
        clock_offset=args.clock_offset, logger=logger, cmd_log=args.cmd_log), args.truth)


def cmd_local(args, sc: Scenario) -> int:
    from telerecon.local.node import LocalNode

    cfg = sc.config
    listen = rt.parse_address(args.listen, "--listen")
    peer = rt.parse_address(args.peer, "--peer")
    operator = None
    if args.operator == "keyboard":
        from telerecon.local.operator import KeyboardOperator

        try:
            operator = KeyboardOperator(len(cfg.sim.q0))
        except ValueError as e:
            raise ConfigError(str(e)) from None
        print(operator.help_text(), file=sys.stderr, flush=True)
    sync = None
    if args.clock == "sync":
        from telerecon.channel.clocksync import ClockSync

        sync = ClockSync()
    console = _console(args, cfg)

    def close():
        if operator is not None:
            operator.close()
        if console is not None:
            console.close()

    return _run_node(args, cfg, "local", lambda logger: LocalNode(
        cfg, listen, peer, lockstep=args.lockstep, estimates=args.estimates, operator=operator,
        clock_sync=sync, logger=logger, rx_log=args.rx_log, console=console), args.estimates,
        on_close=close)


def _console(args, cfg: Config):
    """The local side's status line and events (telerecon/console.py): on stderr, or on
    ``--console-fd`` (``live`` hands its own stderr over); none with ``--quiet`` or under
    ``--control`` without a console fd."""
    if getattr(args, "quiet", False):
        return None
    fd = getattr(args, "console_fd", None)
    if fd is not None:
        try:
            stream = os.fdopen(fd, "w", buffering=1, closefd=True)
        except OSError as e:
            raise rt.LiveError(f"--console-fd {fd}: {e.strerror}") from None
    elif args.control:
        return None
    else:
        stream = sys.stderr
    from telerecon.console import for_local

    return for_local(cfg, args.clock, stream, lockstep=args.lockstep)


def cmd_link(args, sc: Scenario) -> int:
    from telerecon.channel.relay import Relay

    cfg = sc.config

    def pair(text: str, flag: str):
        a, sep, b = text.partition(",") if "," in text else _split_pair(text, flag)
        return rt.parse_address(a, flag), rt.parse_address(b, flag)

    # The relay binds its sockets, then loads its compiled loop (numba: up to a second or
    # two): a Ctrl-C in that time ends the run as cleanly as one during it does.
    with Stop() as early:
        relay = Relay(cfg, pair(args.up, "--up"), pair(args.down, "--down"),
                      lockstep=args.lockstep, packet_log=args.packet_log,
                      rt_priority=args.rt_priority)
    try:
        handshake(args.control)
        with Stop() as stop:
            stop.got += early.got
            relay.run(stop, _steps(cfg, args.duration) if args.lockstep or args.duration
                      else None)
        stats = relay.stats()
    finally:
        relay.close()
    if not args.control and not args.json:
        print(json.dumps(stats), file=sys.stderr)
    _emit(stats, args)
    return 0


def _split_pair(text: str, flag: str) -> tuple[str, str, str]:
    """``LISTEN:TARGET`` as host:port:host:port (the issue's spelling) or ``A,B``."""
    parts = text.split(":")
    if len(parts) != 4:
        raise rt.LiveError(f"{flag} wants LISTEN,TARGET as HOST:PORT,HOST:PORT, got {text!r}")
    return f"{parts[0]}:{parts[1]}", ":", f"{parts[2]}:{parts[3]}"


# ---------------------------------------------------------------------- live: all three


def go_lead(cfg: Config, clock: str) -> float:
    """The wall-clock time from GO to tick 0 (s).

    With ``--clock sync`` the local side's first command (sent at GO) has to
    reach the remote before tick 0, so that the first state packets carry its
    echo and the first samples can be aged (the forward link's largest delay
    plus a margin).
    """
    if clock != "sync":
        return GO_LEAD_S
    f = cfg.channel.forward
    return GO_LEAD_S + f.delay + abs(f.delay_amplitude) + 5 * f.jitter + 0.2


def _sets(overrides: list[str]) -> list[str]:
    out = []
    for s in overrides:
        out += ["--set", s]
    return out


def run_live(sc_source: str, overrides: list[str], sc: Scenario, *, lockstep: bool = False,
             save: str | None = None, connect: str | None = None, recording_id: str | None =
             None, clock_offset: float = 0.0, clock: str = "shared",
             keep_dir: str | None = None, stop=lambda: False,
             operator: str | None = None, rt_priority: int | None = None,
             quiet: bool = False) -> dict[str, Any]:
    """Run the three processes, score the run; return the ``--json`` object.

    Unless ``quiet``, the local process prints its console (telerecon/console.py) on
    this process's stderr, when it has one."""
    cfg = sc.config
    base = [sys.executable, "-m", "telerecon"]
    tmp = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix="telerecon-live-"))
    tmp.mkdir(parents=True, exist_ok=True)
    addr = f"{HOST}:{{}}".format
    rid = recording_id
    t_start = time.perf_counter()
    done = False
    cfd = None
    try:
        up_l, down_l, remote_l, local_l = rt.free_udp_ports(HOST, 4)  # a failure: no folder left
        def viewer(name):
            if save:
                return ["--save", str(tmp / f"{name}.rrd"), "--recording-id", rid]
            if connect:
                return ["--connect", connect, "--recording-id", rid]
            return []

        sets = _sets(overrides)
        lk = ["--lockstep"] if lockstep else []
        cfd = None if quiet else _stderr_copy()
        console = ["--quiet"] if cfd is None else ["--console-fd", str(cfd)]
        # every way out of this block (an error, Ctrl-C) ends the processes still running
        with Supervisor(grace=STOP_GRACE_S) as sup:
            link = sup.start("link", [*base, "link", sc_source, *sets, "--up",
                                      f"{addr(up_l)},{addr(remote_l)}", "--down",
                                      f"{addr(down_l)},{addr(local_l)}", "--control", *lk,
                                      "--packet-log", str(tmp / "relay"),
                                      *([] if rt_priority is None else ["--rt-priority",
                                                                        str(rt_priority)])])
            remote = sup.start("remote", [*base, "remote", sc_source, *sets, "--listen",
                                          addr(remote_l), "--peer", addr(down_l), "--control",
                                          *lk, "--truth", str(tmp / "truth.f64"), "--cmd-log",
                                          str(tmp / "commands.f64"), "--clock-offset",
                                          repr(clock_offset), *viewer("remote")])
            local = sup.start("local", [*base, "local", sc_source, *sets, "--listen",
                                        addr(local_l), "--peer", addr(up_l), "--control", *lk,
                                        "--estimates", str(tmp / "estimates.f64"), "--rx-log",
                                        str(tmp / "states.f64"), "--clock", clock,
                                        *viewer("local"), *console,
                                        *(["--operator", operator] if operator else [])],
                              terminal=operator is not None,
                              pass_fds=() if cfd is None else (cfd,))
            if cfd is not None:
                os.close(cfd)
                cfd = None
            sup.ready(READY_TIMEOUT_S, stop)
            sup.go(rt.clock() + go_lead(cfg, clock))
            prefetch = _Prefetch() if lockstep and _Prefetch.may_restore() else None
            wall = 0.0 if lockstep else cfg.sim.T
            remote_stats = remote.finish(wall + FINISH_MARGIN_S + (600 if lockstep else 0))
            local_stats = local.finish(FINISH_MARGIN_S)
            if not lockstep:
                time.sleep(0.05)
                link.terminate()
            link_stats = link.finish(FINISH_MARGIN_S)
            elapsed = time.perf_counter() - t_start
        if prefetch is not None:
            prefetch.end()
        out = score_live(cfg, tmp, remote_stats, local_stats, link_stats, lockstep)
        out["elapsed_s"] = round(elapsed, 3)
        if save:
            out["_parts"] = [str(tmp / "remote.rrd"), str(tmp / "local.rrd")]
        out["_dir"] = str(tmp)
        done = True
        return out
    finally:
        if cfd is not None:  # a process failed to start before the local one took it
            os.close(cfd)
        if not done and not keep_dir:  # Ctrl-C or an error: no trajectories left in /tmp
            shutil.rmtree(tmp, ignore_errors=True)


def _stderr_copy() -> int | None:
    """A copy of this process's stderr for the local process's console (None: there is no
    file descriptor behind sys.stderr, as in a test that captures it)."""
    try:
        return os.dup(sys.stderr.fileno())
    except (AttributeError, OSError, ValueError):
        return None


def cleanup(out: dict) -> None:
    d = out.get("_dir")
    if d:
        shutil.rmtree(d, ignore_errors=True)


# ---------------------------------------------------------------------- the recording


def log_errors(out: dict, sc: Scenario, *, save: str | None, sink, recording_id: str) -> None:
    """Add eps1, eps2 (aligned after the run) to the shared recording; with ``save``,
    merge the three parts into one ``.rrd``."""
    import rerun as rr

    from telerecon.engine import Case
    from telerecon.files import AtomicFile
    from telerecon.rrlog import RerunLogger, blueprint, joint_names
    from telerecon.sinks import APP_ID, make_parents, remove_dirs, rerun_binary

    cfg = sc.config
    tmp = Path(out["_dir"])
    methods = estimate_methods(tmp)
    tc, ec = layouts(cfg, methods)
    case = Case("", {}, cfg)
    if save:
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        rec.save(str(tmp / "errors.rrd"),
                 default_blueprint=blueprint([case], joint_names(cfg)))
    else:
        rec = sink.rec
    logger = RerunLogger(rec, [case])
    for truth, est in aligned(cfg, tmp):
        t = truth[:, tc["tick"]] * cfg.sim.dt
        x1 = {m: est[:, ec[f"x1/{m}"]] for m in methods}
        x2 = {m: est[:, ec[f"x2/{m}"]] for m in methods}
        logger.on_errors(int(truth[0, tc["tick"]]), t, truth[:, tc["q"]], truth[:, tc["qd"]],
                         x1, x2)
    if not save:
        return
    rec.disconnect()
    target = AtomicFile(Path(save))
    # as `run --save` does: missing folders are made (recordings/ too), and removed again
    # if the merge fails
    made = make_parents(target.path, save)
    parts = [str(tmp / "errors.rrd"), *out["_parts"]]
    r = subprocess.run([rerun_binary(), "rrd", "merge", *parts, "-o", str(target.tmp)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        target.abort()
        remove_dirs(made)
        lines = (r.stderr or r.stdout).strip().splitlines()
        raise ConfigError(f"--save: merging the recording failed ({lines[-1] if lines else ''})")
    target.commit()
